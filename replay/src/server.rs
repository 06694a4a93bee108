//! Running the replay server: the `Replay` service with gRPC health and reflection (`v1`
//! and `v1alpha`), explicit message-size limits, periodic checkpoints, and a graceful
//! shutdown that flips health to not-serving, releases blocked calls, gives the calls still
//! open `shutdown_grace_ms` to finish, drops their connections after that, and writes a
//! final checkpoint.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use fa_ddqn_proto::replay::v1::replay_server::ReplayServer as ReplayGrpc;
use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::{TcpListenerStream, UnixListenerStream};
use tracing::{error, info, warn};

use crate::auth::Tokens;
use crate::checkpoint::Checkpointer;
use crate::dial::UnixSocket;
use crate::service::ReplayService;
use crate::shared_buffers::SharedBuffers;
use crate::shm::{ShmIngest, service_name};
use crate::store::{ReplayConfig, ReplayStore};
use crate::tls::{Tls, server_builder, tls_mode};

/// Why the server stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The reflection service could not be built from the descriptor set.
    #[error("cannot build gRPC reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// Shared-memory ingest could not start.
    #[error("shared-memory ingest: {0}")]
    Shm(#[from] crate::shm::ShmError),
    /// A benchmark could not run.
    #[error("benchmark: {0}")]
    Bench(String),
    /// The TLS settings cannot be served.
    #[error("TLS: {0}")]
    Tls(#[from] crate::tls::TlsError),
    /// The transport failed.
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The listening socket's address could not be read.
    #[error("listening socket: {0}")]
    Listener(#[from] std::io::Error),
}

/// A replay server ready to run: tables, settings and where checkpoints go; [`serve`](Self::serve)
/// runs it.
pub struct ReplayServer {
    /// The tables.
    pub store: Arc<ReplayStore>,
    /// Settings.
    pub config: ReplayConfig,
    /// Checkpoints, when a directory was given.
    pub checkpointer: Option<Checkpointer>,
    /// The tokens calls must carry (none: open, the default on loopback).
    pub tokens: Tokens,
    /// TLS (none: plaintext, the default on loopback).
    pub tls: Option<Tls>,
}

impl ReplayServer {
    /// Serves on `listener` until `shutdown` completes.
    pub async fn serve(
        self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServeError> {
        self.serve_also_on(listener, None, shutdown).await
    }

    /// Serves on `listener` and, when given, on `unix` (a same-host learner's and actors'
    /// faster way in: the same tables, service and tokens, in plaintext whatever TLS the TCP
    /// port speaks) until `shutdown` completes; the socket's file goes with the server.
    pub async fn serve_also_on(
        self,
        listener: TcpListener,
        mut unix: Option<UnixSocket>,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServeError> {
        let Self {
            store,
            config,
            checkpointer,
            tokens,
            tls,
        } = self;
        let authenticated = tokens.required();
        let service = ReplayService::new(
            Arc::clone(&store),
            checkpointer.clone(),
            Duration::from_millis(config.insert_timeout_ms),
            config.limits.clone(),
            config.max_message_bytes,
            tokens,
        );
        let replay = SharedBuffers::new(service, config.max_message_bytes);

        let (health, health_service) = tonic_health::server::health_reporter();
        health.set_serving::<ReplayGrpc<ReplayService>>().await;
        let reflection = || {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(fa_ddqn_proto::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        };
        let reflection_v1 = reflection().build_v1()?;
        let reflection_v1alpha = reflection().build_v1alpha()?;

        let periodic = checkpointer.clone().filter(|_| config.checkpoint_interval_s > 0).map(|c| {
            let store = Arc::clone(&store);
            let every = Duration::from_secs(config.checkpoint_interval_s);
            tokio::spawn(async move {
                let mut wait = every;
                loop {
                    tokio::time::sleep(wait).await;
                    let (writer, store) = (c.clone(), Arc::clone(&store));
                    match tokio::task::spawn_blocking(move || writer.write(&store)).await {
                        Ok(Ok(_)) => {}
                        Ok(Err(e)) => error!(error = %e, failures = c.stats().failing.get(), "periodic checkpoint failed; the previous ones are kept, serving goes on, retrying"),
                        Err(e) => error!(error = %e, "periodic checkpoint task failed"),
                    }
                    // The writer counts its failures in a row (0 after a success).
                    wait = retry_wait(every, c.stats().failing.get());
                }
            })
        });

        let addr = listener.local_addr()?;
        let ingests = if config.shm_ingest {
            let timeout = Duration::from_millis(config.insert_timeout_ms);
            store
                .tables()
                .map(|t| {
                    ShmIngest::start(Arc::clone(t), &service_name(addr.port(), t.name()), timeout)
                })
                .collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };

        // One set of services, served on the TCP port (with its TLS) and on the Unix socket.
        let router = |tls: Option<&Tls>| -> Result<_, ServeError> {
            Ok(server_builder(tls)?
                .add_service(health_service.clone())
                .add_service(reflection_v1.clone())
                .add_service(reflection_v1alpha.clone())
                .add_service(replay.clone()))
        };
        let tcp_router = router(tls.as_ref())?;
        let unix_listener = unix.as_mut().and_then(UnixSocket::take_listener);
        let unix_router = unix_listener.as_ref().map(|_| router(None)).transpose()?;
        let tls_mode = tls_mode(tls.as_ref());
        let unix_socket = unix.as_ref().map(|u| u.path().display().to_string());
        info!(%addr, unix_socket, tables = store.tables().count(), authenticated, tls = tls_mode, "replay server listening");
        let closing_store = Arc::clone(&store);
        let closing_health = health.clone();
        // Set when shutdown has begun: from then on the open calls have `grace` to end.
        let (draining, drained) = tokio::sync::oneshot::channel::<()>();
        let grace = Duration::from_millis(config.shutdown_grace_ms);
        // Large messages need small HTTP/2 control frames answered at once: Nagle's
        // algorithm with delayed ACKs stalls them for tens of milliseconds.
        let incoming = TcpListenerStream::new(listener).map(|stream| {
            stream.inspect(|s| {
                if let Err(e) = s.set_nodelay(true) {
                    tracing::warn!(error = %e, "cannot set TCP_NODELAY");
                }
            })
        });
        // The Unix socket's server stops when the TCP port's does.
        let (stopping, stop) = tokio::sync::watch::channel(false);
        let tcp_serving = tcp_router.serve_with_incoming_shutdown(incoming, async move {
            shutdown.await;
            info!("replay server shutting down");
            closing_health
                .set_not_serving::<ReplayGrpc<ReplayService>>()
                .await;
            closing_store.close();
            let _ = stopping.send(true);
            let _ = draining.send(());
        });
        let unix_serving = async move {
            let (Some(router), Some(listener)) = (unix_router, unix_listener) else {
                return Ok(());
            };
            let mut stop = stop;
            router
                .serve_with_incoming_shutdown(incoming_unix(listener), async move {
                    let _ = stop.wait_for(|stopping| *stopping).await;
                })
                .await
        };
        let serving = async { tokio::try_join!(tcp_serving, unix_serving) };
        let grace_over = async move {
            match drained.await {
                Ok(()) => tokio::time::sleep(grace).await,
                // The server ended before shutdown began: `serving` is ready with it.
                Err(_) => std::future::pending().await,
            }
        };
        tokio::select! {
            served = serving => {
                served?;
            }
            () = grace_over => warn!(
                grace_ms = config.shutdown_grace_ms,
                "calls still open after the shutdown grace; dropping their connections"
            ),
        }

        if let Some(task) = periodic {
            task.abort();
        }
        for ingest in ingests {
            if let Err(e) = tokio::task::spawn_blocking(move || ingest.stop()).await {
                error!(error = %e, "shared-memory ingest did not stop cleanly");
            }
        }
        if let Some(c) = checkpointer {
            let store = Arc::clone(&store);
            match tokio::task::spawn_blocking(move || c.write(&store)).await {
                Ok(Ok(summary)) => {
                    info!(path = %summary.path.display(), "final checkpoint written")
                }
                Ok(Err(e)) => {
                    error!(error = %e, "final checkpoint failed; the previous one is kept")
                }
                Err(e) => error!(error = %e, "final checkpoint task failed"),
            }
        }
        Ok(())
    }
}

/// The connections of `listener`, their send buffers sized for batches.
fn incoming_unix(
    listener: tokio::net::UnixListener,
) -> impl tokio_stream::Stream<Item = std::io::Result<tokio::net::UnixStream>> {
    UnixListenerStream::new(listener).map(|stream| stream.inspect(crate::dial::size_buffer))
}

/// The wait before the next periodic checkpoint: `every` while checkpoints work (no
/// `failures` in a row), else a retry sooner, 1 s doubling per failure up to `every`.
fn retry_wait(every: Duration, failures: i64) -> Duration {
    if failures <= 0 {
        return every;
    }
    let doubling = u32::try_from((failures - 1).min(16)).unwrap_or(16);
    Duration::from_secs(1u64 << doubling).min(every)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_checkpoints_are_retried_sooner_doubling_up_to_the_interval() {
        let every = Duration::from_secs(30);
        assert_eq!(retry_wait(every, 0), every);
        let waits: Vec<u64> = (1..=7).map(|n| retry_wait(every, n).as_secs()).collect();
        assert_eq!(waits, [1, 2, 4, 8, 16, 30, 30]);
        assert_eq!(retry_wait(every, i64::MAX), every);
        assert_eq!(
            retry_wait(Duration::from_millis(500), 1),
            Duration::from_millis(500)
        );
    }
}
