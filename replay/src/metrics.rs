//! Prometheus metrics of the replay tables: a plain-text exposition (format 0.0.4) rendered
//! from each table's info, served at `GET /metrics` by a minimal HTTP/1.1 responder that
//! other roles reuse with their own text ([`serve_text`]).

use std::fmt::Write as _;
use std::future::Future;
use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tracing::{debug, info};

use crate::store::ReplayStore;

/// Largest request head read before answering.
const MAX_REQUEST_BYTES: usize = 8 << 10;

/// The metrics of every table in Prometheus text format.
pub fn render(store: &ReplayStore) -> String {
    let infos: Vec<_> = store.tables().map(|t| t.info()).collect();
    let mut out = String::new();
    let mut family =
        |name: &str, kind: &str, help: &str, values: &mut dyn Iterator<Item = (String, f64)>| {
            let _ = writeln!(out, "# HELP {name} {help}");
            let _ = writeln!(out, "# TYPE {name} {kind}");
            for (labels, value) in values {
                let _ = writeln!(out, "{name}{{{labels}}} {value}");
            }
        };
    let per_table = |f: fn(&crate::TableInfo) -> f64| {
        infos
            .iter()
            .map(move |i| (format!("table=\"{}\"", i.config.name), f(i)))
            .collect::<Vec<_>>()
            .into_iter()
    };
    let per_operation = |f: fn(&crate::TableInfo, bool) -> f64| {
        infos
            .iter()
            .flat_map(move |i| {
                [("insert", true), ("sample", false)].map(|(op, insert)| {
                    (
                        format!("table=\"{}\",operation=\"{op}\"", i.config.name),
                        f(i, insert),
                    )
                })
            })
            .collect::<Vec<_>>()
            .into_iter()
    };
    family(
        "fa_ddqn_replay_items",
        "gauge",
        "Items held.",
        &mut per_table(|i| i.size as f64),
    );
    family(
        "fa_ddqn_replay_capacity_items",
        "gauge",
        "Most items held.",
        &mut per_table(|i| i.config.capacity as f64),
    );
    family(
        "fa_ddqn_replay_bytes",
        "gauge",
        "Bytes held.",
        &mut per_table(|i| i.bytes as f64),
    );
    family(
        "fa_ddqn_replay_inserts_total",
        "counter",
        "Items inserted.",
        &mut per_table(|i| i.inserts as f64),
    );
    family(
        "fa_ddqn_replay_samples_total",
        "counter",
        "Items handed out by Sample.",
        &mut per_table(|i| i.samples as f64),
    );
    family(
        "fa_ddqn_replay_evictions_total",
        "counter",
        "Items evicted or removed.",
        &mut per_table(|i| i.evictions as f64),
    );
    family(
        "fa_ddqn_replay_priority_sum",
        "gauge",
        "Sum of priority^alpha.",
        &mut per_table(|i| i.priority_total),
    );
    family(
        "fa_ddqn_replay_priority_max",
        "gauge",
        "Largest priority set.",
        &mut per_table(|i| i.max_priority),
    );
    family(
        "fa_ddqn_replay_rate_limiter_diff",
        "gauge",
        "inserts * samples_per_insert - samples.",
        &mut per_table(|i| i.limiter_diff),
    );
    family(
        "fa_ddqn_replay_rate_limiter_blocked_calls",
        "gauge",
        "Calls the rate limiter holds back now.",
        &mut per_operation(|i, insert| {
            f64::from(if insert {
                i.waits.blocked_inserts
            } else {
                i.waits.blocked_samples
            })
        }),
    );
    family(
        "fa_ddqn_replay_rate_limiter_wait_seconds_total",
        "counter",
        "Time calls spent held back by the rate limiter.",
        &mut per_operation(|i, insert| {
            if insert {
                i.waits.insert_wait.as_secs_f64()
            } else {
                i.waits.sample_wait.as_secs_f64()
            }
        }),
    );
    family(
        "fa_ddqn_replay_rate_limiter_timeouts_total",
        "counter",
        "Calls that gave up waiting for the rate limiter.",
        &mut per_operation(|i, insert| {
            (if insert {
                i.waits.insert_timeouts
            } else {
                i.waits.sample_timeouts
            }) as f64
        }),
    );
    out
}

/// Serves the tables' metrics at `GET /metrics` on `listener` until `shutdown` completes.
pub async fn serve(
    listener: TcpListener,
    store: Arc<ReplayStore>,
    shutdown: impl Future<Output = ()>,
) {
    serve_text(listener, Arc::new(move || render(&store)), shutdown).await;
}

/// The text a metrics endpoint answers with, rendered per request.
pub type RenderMetrics = Arc<dyn Fn() -> String + Send + Sync>;

/// Serves `GET /metrics` with the text `render` gives on `listener` until `shutdown`
/// completes.
pub async fn serve_text(
    listener: TcpListener,
    render: RenderMetrics,
    shutdown: impl Future<Output = ()>,
) {
    if let Ok(addr) = listener.local_addr() {
        info!(%addr, "metrics listening");
    }
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    let render = Arc::clone(&render);
                    tokio::spawn(async move {
                        if let Err(e) = answer(stream, &*render).await {
                            debug!(error = %e, "metrics request failed");
                        }
                    });
                }
                Err(e) => debug!(error = %e, "metrics accept failed"),
            },
        }
    }
}

async fn answer(
    mut stream: TcpStream,
    render: &(dyn Fn() -> String + Send + Sync),
) -> std::io::Result<()> {
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < MAX_REQUEST_BYTES {
        let n = stream.read(&mut buf).await?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let request_line = head.split(|&b| b == b'\r').next().unwrap_or_default();
    let (status, body) =
        if request_line.starts_with(b"GET /metrics ") || request_line == b"GET /metrics" {
            ("200 OK", render())
        } else {
            (
                "404 Not Found",
                "only GET /metrics is served here\n".to_owned(),
            )
        };
    let response = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(response.as_bytes()).await?;
    stream.shutdown().await
}
