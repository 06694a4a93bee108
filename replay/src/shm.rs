//! Same-host ingest over iceoryx2 shared memory: actors publish transitions as a fixed-size
//! `repr(C)` header plus one byte slice, and the replay server receives them into the same
//! table through the same validation as gRPC inserts.
//!
//! The slice holds, for the state and then the next state, the sections `rgb`, `depth_f16`,
//! `similarity`, `fixture` and `occupancy` in the layout of `replay.proto`. The service
//! (`fa-ddqn/replay/<table>`) does not overflow: a publisher whose subscriber is behind waits
//! (backpressure) instead of dropping data. Rejected samples are logged and counted.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use bytes::Bytes;
use fa_ddqn_proto::replay::v1 as pb;
use iceoryx2::prelude::*;
use tracing::{debug, info, warn};

use fa_ddqn_check::InvalidField;
use fa_ddqn_experience::Transition;

use crate::table::Table;
use crate::transition::TransitionWire;

/// Version of the header layout; a receiver rejects other versions.
pub const SHM_FORMAT_VERSION: u32 = 1;
/// Longest actor id carried in the header, bytes.
pub const ACTOR_ID_BYTES: usize = 32;
/// Samples a subscriber buffers before publishers wait.
const SUBSCRIBER_BUFFER: usize = 16;
/// Pause before sending a sample again that no receiver took.
const RESEND_WAIT: Duration = Duration::from_micros(200);
/// How often the ingest thread checks for shutdown while idle.
const IDLE_WAIT: Duration = Duration::from_micros(50);
/// Empty polls that only yield the core before the ingest thread sleeps: a publisher that
/// is copying its next transition is usually back within them, and a sleep would add its
/// wake-up latency to every transition.
const SPIN_POLLS: u32 = 64;

/// The fixed-size header of one shared-memory transition.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("FaDdqnShmTransitionHeaderV1")]
#[allow(unsafe_code)] // The derive implements the unsafe marker trait for this plain-data type.
pub struct ShmHeader {
    /// [`SHM_FORMAT_VERSION`].
    pub format_version: u32,
    /// Heightmap rows.
    pub height: u32,
    /// Heightmap columns.
    pub width: u32,
    /// Action row.
    pub row: u32,
    /// Action column.
    pub col: u32,
    /// Action rotation index.
    pub rotation: u32,
    /// Reward.
    pub reward: f32,
    /// 1 when the next state ended the episode.
    pub terminal: u32,
    /// Step within the episode.
    pub step: u32,
    /// Bytes of `actor` in use.
    pub actor_len: u32,
    /// The actor's episode counter.
    pub episode: u64,
    /// Initial priority.
    pub priority: f64,
    /// Actor id, UTF-8.
    pub actor: [u8; ACTOR_ID_BYTES],
}

/// Why shared-memory transport failed.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// iceoryx2 refused an operation.
    #[error("iceoryx2 {operation}: {message}")]
    Iceoryx {
        /// What was attempted.
        operation: &'static str,
        /// iceoryx2's error.
        message: String,
    },
    /// No receiver took the transition within the publisher's timeout (no replay server
    /// listening, or one that stays too far behind).
    #[error("no receiver took the transition within {waited:?}")]
    NotDelivered {
        /// How long the publisher kept trying.
        waited: Duration,
    },
    /// The transition cannot be sent as is.
    #[error(transparent)]
    Invalid(#[from] InvalidField),
}

fn iceoryx(operation: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> ShmError {
    move |e| ShmError::Iceoryx {
        operation,
        message: format!("{e:?}"),
    }
}

/// The iceoryx2 service name of `table`'s ingest at the replay server whose gRPC port is
/// `port`: replay servers on one host listen on different ports, so two runs' transitions
/// never mix.
pub fn service_name(port: u16, table: &str) -> String {
    format!("fa-ddqn/replay/{port}/{table}")
}

fn payload_len(height: u32, width: u32) -> usize {
    let n = height as usize * width as usize;
    2 * (3 * n + 2 * n + n + n + n.div_ceil(8))
}

type Port =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ShmHeader>;

fn open_service(node: &Node<ipc::Service>, service: &str) -> Result<Port, ShmError> {
    let name: ServiceName = service
        .try_into()
        .map_err(|e| iceoryx("service name")(&e))?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<ShmHeader>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .history_size(0)
        .max_publishers(64)
        .max_subscribers(4)
        .open_or_create()
        .map_err(|e| iceoryx("open service")(&e))
}

fn node() -> Result<Node<ipc::Service>, ShmError> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| iceoryx("create node")(&e))
}

/// Publishes transitions of one table into shared memory. Not `Send`: create it on the
/// thread that uses it.
pub struct ShmPublisher {
    timeout: Duration,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ShmHeader>,
    _service: Port,
    _node: Node<ipc::Service>,
}

impl ShmPublisher {
    /// A publisher on `service` (see [`service_name`]), sized for `height × width`
    /// observations; a transition that no receiver takes within `timeout` is reported as
    /// not delivered.
    pub fn new(
        service: &str,
        height: u32,
        width: u32,
        timeout: Duration,
    ) -> Result<Self, ShmError> {
        let node = node()?;
        let service = open_service(&node, service)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(payload_len(height, width))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| iceoryx("create publisher")(&e))?;
        Ok(Self {
            timeout,
            publisher,
            _service: service,
            _node: node,
        })
    }

    /// Writes one transition into shared memory and sends it; waits while the receiver's
    /// buffer is full.
    pub fn publish(
        &self,
        transition: &Transition,
        priority: f64,
        actor: &str,
    ) -> Result<(), ShmError> {
        if actor.len() > ACTOR_ID_BYTES {
            return Err(
                InvalidField::new("actor", format!("longer than {ACTOR_ID_BYTES} bytes")).into(),
            );
        }
        let (s, t) = (&transition.state, &transition.next_state);
        let sections: Vec<&Bytes> = s.sections().into_iter().chain(t.sections()).collect();
        let len: usize = sections.iter().map(|b| b.len()).sum();
        let mut header = ShmHeader {
            format_version: SHM_FORMAT_VERSION,
            height: s.height,
            width: s.width,
            row: transition.action.row,
            col: transition.action.col,
            rotation: transition.action.rotation,
            reward: transition.reward,
            terminal: u32::from(transition.terminal),
            step: transition.step,
            actor_len: actor.len() as u32,
            episode: transition.episode,
            priority,
            actor: [0; ACTOR_ID_BYTES],
        };
        header.actor[..actor.len()].copy_from_slice(actor.as_bytes());
        // iceoryx2 reports a sample it could not deliver (the receiver's buffer full and its
        // own wait given up) by delivering it to nobody: send again until it lands.
        let started = std::time::Instant::now();
        loop {
            let mut sample = self
                .publisher
                .loan_slice(len)
                .map_err(|e| iceoryx("loan")(&e))?;
            *sample.user_header_mut() = header;
            let payload = sample.payload_mut();
            let mut at = 0;
            for section in &sections {
                payload[at..at + section.len()].copy_from_slice(section);
                at += section.len();
            }
            if sample.send().map_err(|e| iceoryx("send")(&e))? > 0 {
                return Ok(());
            }
            if started.elapsed() > self.timeout {
                return Err(ShmError::NotDelivered {
                    waited: started.elapsed(),
                });
            }
            std::thread::sleep(RESEND_WAIT);
        }
    }
}

/// Decodes one received sample into a wire transition (copying out of shared memory once,
/// into one buffer whose sections the observations share), so that
/// [`Transition::from_proto`] applies the same validation as for gRPC.
fn decode(header: &ShmHeader, payload: &[u8]) -> Result<(pb::Transition, f64), InvalidField> {
    if header.format_version != SHM_FORMAT_VERSION {
        return Err(InvalidField::new(
            "header.format_version",
            format!(
                "is {}, this server reads {SHM_FORMAT_VERSION}",
                header.format_version
            ),
        ));
    }
    let expected = payload_len(header.height, header.width);
    if payload.len() != expected {
        return Err(InvalidField::new(
            "payload",
            format!(
                "has {} bytes, expected {expected} for {}x{}",
                payload.len(),
                header.height,
                header.width
            ),
        ));
    }
    let n = header.height as usize * header.width as usize;
    // One copy into one buffer; the sections are views of it.
    let buffer = Bytes::copy_from_slice(payload);
    let mut at = 0;
    let mut take = |len: usize| {
        let bytes = buffer.slice(at..at + len);
        at += len;
        bytes
    };
    let mut observation = || pb::Observation {
        height: header.height,
        width: header.width,
        rgb: take(3 * n),
        depth_f16: take(2 * n),
        similarity: take(n),
        fixture: take(n),
        occupancy: take(n.div_ceil(8)),
    };
    let state = observation();
    let next_state = observation();
    let actor_len = (header.actor_len as usize).min(ACTOR_ID_BYTES);
    let actor = std::str::from_utf8(&header.actor[..actor_len])
        .map_err(|_| InvalidField::new("header.actor", "is not UTF-8"))?
        .to_owned();
    let transition = pb::Transition {
        state: Some(state),
        action: Some(pb::Action {
            row: header.row,
            col: header.col,
            rotation: header.rotation,
        }),
        reward: header.reward,
        next_state: Some(next_state),
        terminal: header.terminal != 0,
        actor,
        episode: header.episode,
        step: header.step,
    };
    Ok((transition, header.priority))
}

/// Counters of an ingest thread.
#[derive(Debug, Default)]
pub struct IngestStats {
    /// Samples received.
    pub received: AtomicU64,
    /// Samples stored.
    pub inserted: AtomicU64,
    /// Samples rejected (invalid, or refused by the table).
    pub rejected: AtomicU64,
}

/// A thread that receives a table's shared-memory transitions until stopped.
pub struct ShmIngest {
    stop: Arc<AtomicBool>,
    stats: Arc<IngestStats>,
    thread: Option<JoinHandle<Result<(), ShmError>>>,
}

impl ShmIngest {
    /// Starts receiving `service` (see [`service_name`]) into `table`; inserts wait up to
    /// `insert_timeout` for the rate limiter (while they wait, publishers feel the
    /// backpressure).
    pub fn start(
        table: Arc<Table>,
        service: &str,
        insert_timeout: Duration,
    ) -> Result<Self, ShmError> {
        let service = service.to_owned();
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(IngestStats::default());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = {
            let (stop, stats) = (Arc::clone(&stop), Arc::clone(&stats));
            std::thread::Builder::new()
                .name(format!("shm-ingest-{}", table.name()))
                .spawn(move || {
                    ingest_loop(&table, &service, insert_timeout, &stop, &stats, &ready_tx)
                })
                .map_err(|e| ShmError::Iceoryx {
                    operation: "spawn ingest thread",
                    message: e.to_string(),
                })?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                stop,
                stats,
                thread: Some(thread),
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => match thread.join() {
                Ok(Err(e)) => Err(e),
                _ => Err(ShmError::Iceoryx {
                    operation: "start ingest",
                    message: "the thread died".into(),
                }),
            },
        }
    }

    /// The thread's counters.
    pub fn stats(&self) -> &IngestStats {
        &self.stats
    }

    /// Stops the thread after the sample in hand.
    pub fn stop(mut self) -> Result<(), ShmError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(ShmError::Iceoryx {
                operation: "ingest thread",
                message: "panicked".into(),
            }),
            None => Ok(()),
        }
    }
}

impl Drop for ShmIngest {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn ingest_loop(
    table: &Table,
    service_name: &str,
    insert_timeout: Duration,
    stop: &AtomicBool,
    stats: &IngestStats,
    ready: &std::sync::mpsc::Sender<Result<(), ShmError>>,
) -> Result<(), ShmError> {
    let setup = || -> Result<_, ShmError> {
        let node = node()?;
        let service = open_service(&node, service_name)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| iceoryx("create subscriber")(&e))?;
        Ok((node, service, subscriber))
    };
    let (_node, _service, subscriber) = match setup() {
        Ok(parts) => {
            let _ = ready.send(Ok(()));
            parts
        }
        Err(e) => {
            let _ = ready.send(Err(ShmError::Iceoryx {
                operation: "start ingest",
                message: e.to_string(),
            }));
            return Err(e);
        }
    };
    info!(service = service_name, "shared-memory ingest ready");
    let mut empty_polls = 0u32;
    while !stop.load(Ordering::Relaxed) {
        let sample = match subscriber.receive() {
            Ok(Some(sample)) => {
                empty_polls = 0;
                sample
            }
            Ok(None) => {
                empty_polls = empty_polls.saturating_add(1);
                if empty_polls <= SPIN_POLLS {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(IDLE_WAIT);
                }
                continue;
            }
            Err(e) => return Err(iceoryx("receive")(&e)),
        };
        stats.received.fetch_add(1, Ordering::Relaxed);
        let decoded = decode(sample.user_header(), sample.payload());
        drop(sample);
        let outcome = decoded
            .and_then(|(wire, priority)| {
                Transition::from_proto("transition", Some(wire), &table.config().shape)
                    .map(|t| (t, priority))
            })
            .map_err(crate::error::ReplayError::from)
            .and_then(|(t, priority)| table.insert(t, priority, insert_timeout));
        match outcome {
            Ok(key) => {
                stats.inserted.fetch_add(1, Ordering::Relaxed);
                debug!(key, "shared-memory insert");
            }
            Err(e) => {
                stats.rejected.fetch_add(1, Ordering::Relaxed);
                warn!(error = %e, "shared-memory transition rejected");
            }
        }
    }
    Ok(())
}
