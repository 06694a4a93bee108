//! TLS and mutual TLS of the replay server, with certificates generated in the test, against
//! a real server on 127.0.0.1: verified clients are served, plaintext clients and clients
//! that trust another CA are not, and with `require_client_cert` a client needs a
//! certificate of the server's CA. Refused connections change nothing and the server keeps
//! serving.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::path::Path;
use std::sync::Arc;

use common::{table_config, wire_transition};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_replay::{
    ReplayConfig, ReplayServer, ReplayStore, Tls, TlsConfig, Tokens, endpoint, generate,
};
use pb::replay_client::ReplayClient;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio_stream::StreamExt;

fn tls_of(config: &TlsConfig) -> Tls {
    Tls::from_config(config).unwrap().unwrap()
}

/// A CA and certificate in a fresh directory.
fn certificates() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path(), &[], 1).unwrap();
    dir
}

struct Server {
    url: String,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
}

async fn serve(tls: Tls) -> Server {
    let config = ReplayConfig {
        tables: vec![table_config(100)],
        checkpoint_interval_s: 0,
        ..ReplayConfig::default()
    };
    let store = Arc::new(ReplayStore::new(&config).unwrap());
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    let server = ReplayServer {
        store,
        config,
        checkpointer: None,
        tokens: Tokens::default(),
        tls: Some(tls),
    };
    let task = tokio::spawn(async move {
        server
            .serve(listener, async {
                let _ = stopped.await;
            })
            .await
            .unwrap();
    });
    Server {
        url: format!("http://{addr}"),
        stop: Some(stop),
        task,
    }
}

impl Server {
    async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.task.await.unwrap();
    }
}

/// The table's size as a client with `tls` sees it, or why it could not ask.
async fn size_seen(url: &str, tls: Option<&Tls>) -> Result<u64, String> {
    let channel = endpoint(url, tls)
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("connect: {e:?}"))?;
    let info = ReplayClient::new(channel)
        .info(pb::InfoRequest::default())
        .await
        .map_err(|s| format!("info: {s}"))?;
    Ok(info.into_inner().tables[0].size)
}

/// Inserts one transition as a client with `tls`.
async fn insert_one(url: &str, tls: &Tls) {
    let channel = endpoint(url, Some(tls)).unwrap().connect().await.unwrap();
    let request = pb::InsertRequest {
        table: String::new(),
        transition: Some(wire_transition(1)),
        priority: 1.0,
    };
    let mut acks = ReplayClient::new(channel)
        .insert(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    assert!(acks.next().await.unwrap().is_ok());
}

fn ca_only(dir: &Path) -> TlsConfig {
    TlsConfig {
        ca_file: Some(dir.join(fa_ddqn_replay::CA_FILE)),
        ..TlsConfig::default()
    }
}

#[tokio::test]
async fn a_tls_server_serves_verified_clients_only() {
    let ours = certificates();
    let theirs = certificates();
    let server = serve(tls_of(&TlsConfig::in_dir(ours.path()))).await;

    let client = tls_of(&ca_only(ours.path()));
    insert_one(&server.url, &client).await;
    assert_eq!(size_seen(&server.url, Some(&client)).await, Ok(1));

    let plain = size_seen(&server.url, None).await;
    assert!(plain.is_err(), "a plaintext client was served: {plain:?}");
    let stranger = size_seen(&server.url, Some(&tls_of(&ca_only(theirs.path())))).await;
    let stranger = stranger.expect_err("a client trusting another CA accepted the server");
    // Both CAs are named alike: the chain is found and its signature fails.
    assert!(stranger.contains("InvalidCertificate"), "{stranger}");
    // A certificate for other names fails the host check.
    let misnamed = TlsConfig {
        server_name: Some("elsewhere.example".into()),
        ..ca_only(ours.path())
    };
    let misnamed = size_seen(&server.url, Some(&tls_of(&misnamed)))
        .await
        .expect_err("a certificate for other names was accepted");
    assert!(misnamed.contains("NotValidForName"), "{misnamed}");

    assert_eq!(
        size_seen(&server.url, Some(&client)).await,
        Ok(1),
        "still serving, nothing lost"
    );
    server.stop().await;
}

#[tokio::test]
async fn mutual_tls_needs_a_client_certificate_of_the_servers_ca() {
    let ours = certificates();
    let theirs = certificates();
    let server = serve(tls_of(&TlsConfig {
        require_client_cert: true,
        ..TlsConfig::in_dir(ours.path())
    }))
    .await;

    let member = tls_of(&TlsConfig::in_dir(ours.path()));
    insert_one(&server.url, &member).await;

    let anonymous = size_seen(&server.url, Some(&tls_of(&ca_only(ours.path())))).await;
    let anonymous = anonymous.expect_err("a client without a certificate was served");
    assert!(anonymous.contains("CertificateRequired"), "{anonymous}");
    // Trusts the server, but shows a certificate of another CA.
    let outsider = TlsConfig {
        ca_file: Some(ours.path().join(fa_ddqn_replay::CA_FILE)),
        ..TlsConfig::in_dir(theirs.path())
    };
    let outsider = size_seen(&server.url, Some(&tls_of(&outsider))).await;
    let outsider = outsider.expect_err("a client with a foreign certificate was served");
    // The server cannot verify the foreign certificate's signature with its CA.
    assert!(outsider.contains("fatal alert"), "{outsider}");

    assert_eq!(size_seen(&server.url, Some(&member)).await, Ok(1));
    server.stop().await;
}
