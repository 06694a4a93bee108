//! Prometheus metrics: the replay tables' collector ([`TablesCollector`], read from each
//! table's [`TableInfo`] at scrape time) and the one metrics endpoint
//! that every role serves ([`serve`]: `GET /metrics` with axum, encoded by
//! `prometheus-client` in the OpenMetrics text format).

use std::future::Future;
use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::http::header::{CONNECTION, CONTENT_TYPE};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeCounterValue};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::{Registry, Unit};
use tokio::net::TcpListener;
use tracing::{info, warn};

use crate::TableInfo;
use crate::store::ReplayStore;

/// The content type of the answers: the OpenMetrics text format.
pub const OPENMETRICS_CONTENT_TYPE: &str =
    "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Reads every table's info at scrape time and encodes one family per figure, labelled
/// `table` (and `operation` for the rate limiter's insert and sample sides).
pub struct TablesCollector {
    store: Arc<ReplayStore>,
}

impl TablesCollector {
    /// A collector of `store`'s tables.
    pub fn new(store: Arc<ReplayStore>) -> Self {
        Self { store }
    }
}

impl std::fmt::Debug for TablesCollector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TablesCollector").finish_non_exhaustive()
    }
}

/// How a family's value is encoded.
#[derive(Clone, Copy)]
enum Kind {
    Gauge,
    Counter,
}

/// A value of either integer or float kind.
#[derive(Clone, Copy)]
enum Number {
    Int(u64),
    Float(f64),
}

/// Encodes one family: its descriptor, then one sample per label set.
fn family<'l>(
    encoder: &mut DescriptorEncoder,
    (name, help, unit, kind): (&str, &str, Option<&Unit>, Kind),
    samples: impl IntoIterator<Item = (Vec<(&'static str, &'l str)>, Number)>,
) -> Result<(), std::fmt::Error> {
    let metric_type = match kind {
        Kind::Gauge => MetricType::Gauge,
        Kind::Counter => MetricType::Counter,
    };
    let mut metric = encoder.encode_descriptor(name, help, unit, metric_type)?;
    for (labels, value) in samples {
        let mut sample = metric.encode_family(&labels)?;
        match (kind, value) {
            (Kind::Gauge, Number::Int(v)) => sample.encode_gauge(&v)?,
            (Kind::Gauge, Number::Float(v)) => sample.encode_gauge(&v)?,
            (Kind::Counter, Number::Int(v)) => counter(&mut sample, &v)?,
            (Kind::Counter, Number::Float(v)) => counter(&mut sample, &v)?,
        }
    }
    Ok(())
}

/// Encodes one counter sample, without an exemplar.
fn counter(
    sample: &mut prometheus_client::encoding::MetricEncoder,
    v: &impl EncodeCounterValue,
) -> Result<(), std::fmt::Error> {
    sample.encode_counter::<prometheus_client::encoding::NoLabelSet, _, f64>(v, None)
}

impl Collector for TablesCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let infos: Vec<TableInfo> = self.store.tables().map(|t| t.info()).collect();
        let per_table = |f: fn(&TableInfo) -> Number| {
            infos
                .iter()
                .map(move |i| (vec![("table", i.config.name.as_str())], f(i)))
        };
        let per_operation = |f: fn(&TableInfo, bool) -> Number| {
            infos.iter().flat_map(move |i| {
                [("insert", true), ("sample", false)].map(|(operation, insert)| {
                    (
                        vec![("table", i.config.name.as_str()), ("operation", operation)],
                        f(i, insert),
                    )
                })
            })
        };
        use Kind::{Counter, Gauge};
        use Number::{Float, Int};
        let e = &mut encoder;
        family(
            e,
            ("fa_ddqn_replay_items", "Items held.", None, Gauge),
            per_table(|i| Int(i.size as u64)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_capacity_items",
                "Most items held.",
                None,
                Gauge,
            ),
            per_table(|i| Int(i.config.capacity as u64)),
        )?;
        family(
            e,
            ("fa_ddqn_replay_bytes", "Bytes held.", None, Gauge),
            per_table(|i| Int(i.bytes)),
        )?;
        family(
            e,
            ("fa_ddqn_replay_inserts", "Items inserted.", None, Counter),
            per_table(|i| Int(i.inserts)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_samples",
                "Items handed out by Sample.",
                None,
                Counter,
            ),
            per_table(|i| Int(i.samples)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_evictions",
                "Items evicted or removed.",
                None,
                Counter,
            ),
            per_table(|i| Int(i.evictions)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_priority_sum",
                "Sum of priority^alpha.",
                None,
                Gauge,
            ),
            per_table(|i| Float(i.priority_total)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_priority_max",
                "Largest priority set.",
                None,
                Gauge,
            ),
            per_table(|i| Float(i.max_priority)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_rate_limiter_diff",
                "inserts * samples_per_insert - samples.",
                None,
                Gauge,
            ),
            per_table(|i| Float(i.limiter_diff)),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_rate_limiter_blocked_calls",
                "Calls the rate limiter holds back now.",
                None,
                Gauge,
            ),
            per_operation(|i, insert| {
                Int(u64::from(if insert {
                    i.waits.blocked_inserts
                } else {
                    i.waits.blocked_samples
                }))
            }),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_rate_limiter_wait",
                "Time calls spent held back by the rate limiter.",
                Some(&Unit::Seconds),
                Counter,
            ),
            per_operation(|i, insert| {
                Float(if insert {
                    i.waits.insert_wait.as_secs_f64()
                } else {
                    i.waits.sample_wait.as_secs_f64()
                })
            }),
        )?;
        family(
            e,
            (
                "fa_ddqn_replay_rate_limiter_timeouts",
                "Calls that gave up waiting for the rate limiter.",
                None,
                Counter,
            ),
            per_operation(|i, insert| {
                Int(if insert {
                    i.waits.insert_timeouts
                } else {
                    i.waits.sample_timeouts
                })
            }),
        )
    }
}

/// A registry holding the collector of `store`'s tables.
pub fn registry(store: Arc<ReplayStore>) -> Registry {
    let mut registry = Registry::default();
    registry.register_collector(Box::new(TablesCollector::new(store)));
    registry
}

/// The metrics endpoint: `GET /metrics` answers `registry` encoded per request; every other
/// path answers 404. Every answer closes its connection (scrapes are seconds apart, and a
/// plain client may read to the end).
pub fn router(registry: Arc<Registry>) -> Router {
    Router::new()
        .route("/metrics", get(scrape))
        .fallback(|| async { (StatusCode::NOT_FOUND, "only GET /metrics is served here\n") })
        .layer(axum::middleware::map_response(
            |mut response: Response| async move {
                response
                    .headers_mut()
                    .insert(CONNECTION, HeaderValue::from_static("close"));
                response
            },
        ))
        .with_state(registry)
}

async fn scrape(State(registry): State<Arc<Registry>>) -> Response {
    let mut body = String::new();
    match prometheus_client::encoding::text::encode(&mut body, &registry) {
        Ok(()) => ([(CONTENT_TYPE, OPENMETRICS_CONTENT_TYPE)], body).into_response(),
        Err(e) => (
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot encode the metrics: {e}\n"),
        )
            .into_response(),
    }
}

/// Serves `registry` at `GET /metrics` on `listener` until `shutdown` completes (then
/// finishes the answers under way). The learner, the actors and the replay server all
/// serve their metrics with it.
pub async fn serve(
    listener: TcpListener,
    registry: Arc<Registry>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    if let Ok(addr) = listener.local_addr() {
        info!(%addr, "metrics listening");
    }
    if let Err(e) = axum::serve(listener, router(registry))
        .with_graceful_shutdown(shutdown)
        .await
    {
        warn!(error = %e, "metrics endpoint failed");
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use fa_ddqn_experience::{GridAction, Observation, Transition, TransitionShape};
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::sync::oneshot;

    use super::*;
    use crate::{ReplayConfig, TableConfig};

    const SHAPE: TransitionShape = TransitionShape {
        height: 8,
        width: 6,
        rotations: 19,
    };

    fn observation() -> Observation {
        let n = (SHAPE.height * SHAPE.width) as usize;
        let rgb = vec![7u8; 3 * n];
        let depth = vec![0.01f32; n];
        let s = vec![0.5f32; n];
        let g = vec![true; n];
        Observation::encode(SHAPE.height, SHAPE.width, &rgb, &depth, &s, &s, &g).unwrap()
    }

    fn store() -> Arc<ReplayStore> {
        let config = ReplayConfig {
            tables: vec![TableConfig {
                capacity: 5,
                shape: SHAPE,
                ..TableConfig::default()
            }],
            ..ReplayConfig::default()
        };
        let store = ReplayStore::new(&config).unwrap();
        let transition = Transition {
            state: observation(),
            action: GridAction {
                row: 1,
                col: 2,
                rotation: 3,
            },
            reward: 1.0,
            next_state: observation(),
            terminal: true,
            actor: "a0".into(),
            episode: 0,
            step: 0,
        };
        let table = store.table("").unwrap();
        for _ in 0..2 {
            table
                .insert(transition.clone(), 1.0, Duration::from_secs(1))
                .unwrap();
        }
        Arc::new(store)
    }

    /// The whole answer to `request` sent to `addr` (the server closes the connection).
    async fn http(addr: std::net::SocketAddr, request: &str) -> String {
        let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut response = String::new();
        tokio::time::timeout(
            Duration::from_secs(10),
            stream.read_to_string(&mut response),
        )
        .await
        .expect("the server closes the connection after answering")
        .unwrap();
        response
    }

    /// Starts the endpoint on a free port; sending on the returned channel stops it.
    async fn start(
        registry: Registry,
    ) -> (
        std::net::SocketAddr,
        oneshot::Sender<()>,
        tokio::task::JoinHandle<()>,
    ) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(serve(listener, Arc::new(registry), async {
            let _ = stopped.await;
        }));
        (addr, stop, task)
    }

    #[tokio::test]
    async fn serves_the_tables_in_openmetrics_text() {
        let (addr, stop, task) = start(registry(store())).await;
        let response = http(addr, "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n").await;
        assert!(response.starts_with("HTTP/1.1 200 OK"), "{response}");
        assert!(
            response
                .to_ascii_lowercase()
                .contains(&format!("content-type: {OPENMETRICS_CONTENT_TYPE}")),
            "{response}"
        );
        for line in [
            "# TYPE fa_ddqn_replay_items gauge\n",
            "fa_ddqn_replay_items{table=\"transitions\"} 2\n",
            "fa_ddqn_replay_capacity_items{table=\"transitions\"} 5\n",
            "# TYPE fa_ddqn_replay_inserts counter\n",
            "fa_ddqn_replay_inserts_total{table=\"transitions\"} 2\n",
            "fa_ddqn_replay_samples_total{table=\"transitions\"} 0\n",
            "fa_ddqn_replay_rate_limiter_blocked_calls{table=\"transitions\",operation=\"insert\"} 0\n",
            "# UNIT fa_ddqn_replay_rate_limiter_wait_seconds seconds\n",
            "fa_ddqn_replay_rate_limiter_wait_seconds_total{table=\"transitions\",operation=\"sample\"} 0.0\n",
            "fa_ddqn_replay_rate_limiter_timeouts_total{table=\"transitions\",operation=\"sample\"} 0\n",
        ] {
            assert!(response.contains(line), "{line} missing from\n{response}");
        }
        assert!(response.ends_with("# EOF\n"), "{response}");
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .expect("the endpoint stops on shutdown")
            .unwrap();
    }

    #[tokio::test]
    async fn other_paths_are_not_found_and_shutdown_stops_it() {
        let (addr, stop, task) = start(Registry::default()).await;
        let response = http(addr, "GET /other HTTP/1.1\r\nHost: x\r\n\r\n").await;
        assert!(response.starts_with("HTTP/1.1 404 Not Found"), "{response}");
        assert!(response.contains("only GET /metrics"), "{response}");
        // An idle connection does not hold the shutdown back.
        let _idle = tokio::net::TcpStream::connect(addr).await.unwrap();
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .expect("the endpoint stops on shutdown")
            .unwrap();
        assert!(tokio::net::TcpStream::connect(addr).await.is_err());
    }
}
