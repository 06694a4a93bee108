//! `fa-ddqn serve-policy`: a trained Q-network as the gRPC `Policy` service
//! (`proto/fa_ddqn/policy/v1/policy.proto`) for a robot, or for a client that drives the
//! simulator.
//!
//! A session is one episode: its own perceiver (segmentation, the tracked objects and
//! their fixture likelihoods Λ_F, the Siamese similarity with the session's target
//! reference) and its [`RepeatMemory`] (the actions that moved nothing since the scene last
//! changed), exactly the per-episode state of an evaluation rollout, so that a client which
//! renders the simulator's orthographic heightmap and applies the returned actions gets
//! `eval`'s episodes (`tests/policy_service.rs`). A camera frame is reprojected onto the
//! heightmap grid first ([`fa_ddqn_perception::reproject`]).
//!
//! The network is shared by the sessions (one forward pass at a time, on blocking threads);
//! sessions are bounded in number and expire when idle; every request is bounded by the
//! transport's message limit and validated before it touches a session, so a bad request
//! changes nothing.

use std::collections::HashMap;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use fa_ddqn_actor::{Perceived, Perceiver, Policy, RepeatMemory};
use fa_ddqn_experience::GridAction;
use fa_ddqn_perception::{ReprojectOptions, object_crop, reproject, segmenter};
use fa_ddqn_proto::policy::v1 as pb;
use fa_ddqn_proto::policy::v1::policy_server::{Policy as PolicyGrpc, PolicyServer};
use fa_ddqn_replay::{Access, Tls, Tokens, server_builder, tls_mode};
use fa_ddqn_sim::{Action, CameraIntrinsics, CameraPose, Heightmap, RgbdFrame, WorkspaceConfig};
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::siamese::load_siamese;
use fa_ddqn_training::systems::System;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Tensor;
use tokio::net::TcpListener;
use tonic::{Request, Response, Status};

use crate::evaluation::{load_policy, siamese_file_for};

/// Limits of one service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServeSettings {
    /// Sessions open at once.
    pub max_sessions: usize,
    /// A session not stepped for this long is closed.
    pub idle_timeout: Duration,
    /// Alternatives one Step may ask for.
    pub max_alternatives: u32,
    /// Largest request or reply, bytes.
    pub max_message_bytes: usize,
}

impl Default for ServeSettings {
    fn default() -> Self {
        Self {
            max_sessions: 16,
            idle_timeout: Duration::from_secs(600),
            max_alternatives: 32,
            max_message_bytes: 16 << 20,
        }
    }
}

/// What the service serves: the policy and how observations become its input.
pub struct PolicyEngine {
    config: RunConfig,
    system: System,
    checkpoint: PathBuf,
    siamese_file: PathBuf,
    policy: Mutex<Policy>,
    reproject: ReprojectOptions,
}

impl std::fmt::Debug for PolicyEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyEngine")
            .field("system", &self.system)
            .field("checkpoint", &self.checkpoint)
            .finish_non_exhaustive()
    }
}

/// Why an engine cannot serve.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The system has no network (Random).
    #[error("system `{0}` has no network to serve (serve a learning system's checkpoint)")]
    NoNetwork(System),
    /// The config segments with the simulator's instance ids, which no camera gives.
    #[error(
        "`perception.segmenter = \"oracle\"` reads the simulator's instance ids, which a camera frame does not carry: serve with the classical segmenter"
    )]
    OracleSegmenter,
    /// `perception.fixture_likelihood = "oracle"` needs the simulator's ground truth.
    #[error(
        "`perception.fixture_likelihood = \"oracle\"` reads the simulator's ground truth (which objects are anchored), which a robot does not have: serve with \"algorithm1\""
    )]
    OracleFixture,
    /// The policy or the Siamese model could not be loaded.
    #[error("{0:#}")]
    Load(anyhow::Error),
}

impl PolicyEngine {
    /// Loads `system`'s policy from `checkpoint` and its Siamese model, built as `config`
    /// says.
    pub fn load(config: RunConfig, system: System, checkpoint: &Path) -> Result<Self, EngineError> {
        if !system.learns() {
            return Err(EngineError::NoNetwork(system));
        }
        if config.perception.segmenter == fa_ddqn_perception::SegmenterKind::Oracle {
            return Err(EngineError::OracleSegmenter);
        }
        if config.perception.fixture_likelihood == fa_ddqn_perception::FixtureSource::Oracle {
            return Err(EngineError::OracleFixture);
        }
        let policy = load_policy(&config, system, checkpoint).map_err(EngineError::Load)?;
        let siamese_file =
            siamese_file_for(&config, Some(checkpoint)).map_err(EngineError::Load)?;
        // Fails now, not at the first session, if the Siamese file does not load.
        let similarity =
            load_siamese(&config, &siamese_file).map_err(|e| EngineError::Load(e.into()))?;
        Perceiver::new(&config.perception, &config.sim, similarity)
            .map_err(|e| EngineError::Load(e.into()))?;
        Ok(Self {
            config,
            system,
            checkpoint: checkpoint.to_path_buf(),
            siamese_file,
            policy: Mutex::new(policy),
            reproject: ReprojectOptions::default(),
        })
    }

    fn workspace(&self) -> &WorkspaceConfig {
        &self.config.sim.workspace
    }

    fn policy(&self) -> MutexGuard<'_, Policy> {
        self.policy.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// A fresh perceiver with the trained target reference.
    fn perceiver(&self) -> Result<Perceiver, Status> {
        let similarity = load_siamese(&self.config, &self.siamese_file)
            .map_err(|e| Status::internal(format!("cannot load the Siamese model: {e}")))?;
        Perceiver::new(&self.config.perception, &self.config.sim, similarity)
            .map_err(|e| Status::internal(format!("cannot build the perceiver: {e}")))
    }

    /// The heightmap of an observation (a frame is reprojected); `field` names it in errors.
    fn heightmap(
        &self,
        observation: Option<pb::Observation>,
        field: &str,
    ) -> Result<Heightmap, Status> {
        let view = observation
            .and_then(|o| o.view)
            .ok_or_else(|| invalid(field, "missing: a camera frame or a heightmap"))?;
        match view {
            pb::observation::View::Heightmap(h) => {
                heightmap_of(h, self.workspace(), &format!("{field}.heightmap"))
            }
            pb::observation::View::Frame(f) => {
                let field = format!("{field}.frame");
                let frame = frame_of(f, &field)?;
                let projected = reproject(&frame, self.workspace(), &self.reproject)
                    .map_err(|e| invalid(&field, &e.to_string()))?;
                Ok(projected.heightmap)
            }
        }
    }

    /// The reference crop of the object under `(row, col)` of `target`'s view.
    fn reference(&self, target: pb::TargetReference) -> Result<Vec<f32>, Status> {
        let view = self.heightmap(target.view, "target.view")?;
        let side = view.resolution;
        let (row, col) = (target.row as usize, target.col as usize);
        if row >= side || col >= side {
            return Err(invalid(
                "target.row/col",
                &format!("({row}, {col}) lies outside the {side}×{side} heightmap"),
            ));
        }
        let objects = segmenter(&self.config.perception, self.workspace())
            .segment(&view)
            .map_err(|e| invalid("target.view", &e.to_string()))?;
        let pixel = (row * side + col) as u32;
        let object = objects
            .iter()
            .find(|o| o.pixels.binary_search(&pixel).is_ok())
            .ok_or_else(|| {
                invalid(
                    "target.row/col",
                    &format!(
                        "no object lies under pixel ({row}, {col}) of the view ({} objects segmented)",
                        objects.len()
                    ),
                )
            })?;
        Ok(object_crop(&view, object, &self.config.perception))
    }

    /// One decision of `session` (see the `Step` rpc).
    fn step(
        &self,
        session: &mut Session,
        obs: &Heightmap,
        previous: pb::PreviousAction,
        alternatives: usize,
        include_maps: bool,
    ) -> Result<pb::StepResponse, Status> {
        let (perceived, moved_nothing) = match (session.last, previous) {
            (None, pb::PreviousAction::Unspecified) => {
                let perceived = session.perceiver.reset(obs).map_err(internal)?;
                session.memory.reset(&obs.height);
                (perceived, false)
            }
            (None, _) => {
                return Err(invalid(
                    "previous",
                    "must be UNSPECIFIED on a session's first step (no action was returned yet)",
                ));
            }
            (Some(_), pb::PreviousAction::Unspecified) => {
                return Err(invalid(
                    "previous",
                    "required after the first step: EXECUTED or NOT_EXECUTED",
                ));
            }
            (Some((grid, action)), previous) => {
                let refused = previous == pb::PreviousAction::NotExecuted;
                let moved_nothing = session.memory.record(grid, refused, &obs.height);
                let perceived = if refused {
                    // Nothing was touched: no evidence for Algorithm 1.
                    session.perceiver.refresh(obs).map_err(internal)?
                } else {
                    session
                        .perceiver
                        .after_action(&action, obs)
                        .map_err(internal)?
                        .0
                };
                (perceived, moved_nothing)
            }
        };
        let policy = self.policy();
        let maps = policy
            .q_maps(&perceived)
            .map_err(internal)?
            .ok_or_else(|| Status::internal("the served policy has no network"))?;
        let excluded = session.memory.repeats();
        let choice = policy
            .choose_with_maps(&perceived, Some(&maps), 0.0, &mut session.rng, excluded)
            .map_err(internal)?;
        let ranked = policy.ranked(&perceived, &maps, excluded, alternatives + 1);
        drop(policy);
        let fallback = if ranked.is_empty() {
            "no valid action (no segmented object offers one): the action is a random one, as eval takes"
                .to_string()
        } else {
            String::new()
        };
        let cell = self.config.model.qmap_downsample;
        let same_cell = |a: &GridAction, b: &GridAction| {
            a.rotation == b.rotation
                && a.row as usize / cell == b.row as usize / cell
                && a.col as usize / cell == b.col as usize / cell
        };
        let q = choice.q.unwrap_or(f32::NAN);
        let (chosen, action) = self.push(choice.action, q)?;
        let alternatives = ranked
            .iter()
            .filter(|(a, _)| !same_cell(a, &choice.action))
            .take(alternatives)
            .map(|&(a, q)| self.push(a, q).map(|(push, _)| push))
            .collect::<Result<Vec<_>, _>>()?;
        session.last = Some((choice.action, action));
        session.steps += 1;
        Ok(pb::StepResponse {
            step: session.steps,
            action: Some(chosen),
            alternatives,
            objects: self.beliefs(&perceived),
            target: perceived.target_object().map_or(-1, |i| i as i32),
            previous_moved_nothing: moved_nothing,
            fallback_reason: fallback,
            maps: if include_maps {
                maps_images(&perceived, &maps)?
            } else {
                Vec::new()
            },
        })
    }

    /// The wire form of grid action `a` with value `q`, and the simulator's action.
    fn push(&self, a: GridAction, q: f32) -> Result<(pb::Push, Action), Status> {
        let angle = self.config.sim.rotations.angle_deg(a.rotation as usize);
        let action = Action::from_pixel(self.workspace(), a.row as usize, a.col as usize, angle)
            .map_err(internal)?;
        let (ux, uy) = action.direction();
        let d = self.config.sim.grasp.push_distance_m;
        let push = pb::Push {
            start: Some(pb::Point {
                x: f64::from(action.x - ux * d),
                y: f64::from(action.y - uy * d),
            }),
            end: Some(pb::Point {
                x: f64::from(action.x),
                y: f64::from(action.y),
            }),
            phi: f64::from(action.phi),
            q,
            row: a.row,
            col: a.col,
            rotation: a.rotation,
        };
        Ok((push, action))
    }

    fn beliefs(&self, perceived: &Perceived) -> Vec<pb::ObjectBelief> {
        let ws = self.workspace();
        let (px, h) = (ws.pixel_size(), ws.half_size());
        perceived
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| pb::ObjectBelief {
                centre: Some(pb::Point {
                    x: f64::from(-h + (o.centre[1] + 0.5) * px),
                    y: f64::from(h - (o.centre[0] + 0.5) * px),
                }),
                pixels: o.pixels.len() as u32,
                similarity: perceived.similarities.get(i).copied().unwrap_or(0.0),
                fixture_likelihood: perceived.likelihoods.get(i).copied().unwrap_or(0.0),
            })
            .collect()
    }

    fn info(&self, settings: &ServeSettings, open: usize) -> pb::InfoResponse {
        let ws = self.workspace();
        pb::InfoResponse {
            system: self.system.to_string(),
            checkpoint: self.checkpoint.display().to_string(),
            side: ws.resolution_px as u32,
            half_size_m: f64::from(ws.half_size()),
            qmap_cell_px: self.config.model.qmap_downsample as u32,
            rotations_rad: self
                .config
                .sim
                .rotations
                .angles_deg()
                .iter()
                .map(|d| f64::from(d.to_radians()))
                .collect(),
            push_distance_m: f64::from(self.config.sim.grasp.push_distance_m),
            max_sessions: settings.max_sessions as u32,
            open_sessions: open as u32,
            max_alternatives: settings.max_alternatives,
            max_message_bytes: settings.max_message_bytes as u64,
            idle_timeout_s: settings.idle_timeout.as_secs(),
        }
    }
}

/// One episode's state.
struct Session {
    perceiver: Perceiver,
    memory: RepeatMemory,
    /// The action the last Step returned, on the grid and in the table frame.
    last: Option<(GridAction, Action)>,
    steps: u32,
    /// Only drawn from where `eval` draws too: on a fully invalid state.
    rng: ChaCha8Rng,
    last_used: Instant,
}

/// The `Policy` gRPC service.
pub struct PolicyService {
    engine: Arc<PolicyEngine>,
    settings: ServeSettings,
    tokens: Tokens,
    sessions: Arc<Mutex<HashMap<String, Arc<Mutex<Session>>>>>,
    incarnation: u64,
    next_id: AtomicU64,
}

impl std::fmt::Debug for PolicyService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyService")
            .field("engine", &self.engine)
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

impl PolicyService {
    /// Serves `engine` within `settings`; with `tokens` set, `Info` needs the read-only or
    /// the read-write token and the session calls the read-write one.
    pub fn new(engine: PolicyEngine, settings: ServeSettings, tokens: Tokens) -> Self {
        Self {
            engine: Arc::new(engine),
            settings,
            tokens,
            sessions: Arc::default(),
            incarnation: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            next_id: AtomicU64::new(1),
        }
    }

    fn sessions(&self) -> MutexGuard<'_, HashMap<String, Arc<Mutex<Session>>>> {
        self.sessions.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Closes the sessions idle for longer than the timeout.
    fn expire(&self) {
        let timeout = self.settings.idle_timeout;
        self.sessions().retain(|_, s| {
            // A session being stepped is in use, not idle.
            s.try_lock()
                .map_or(true, |s| s.last_used.elapsed() <= timeout)
        });
    }

    fn session(&self, id: &str) -> Result<Arc<Mutex<Session>>, Status> {
        self.expire();
        self.sessions().get(id).cloned().ok_or_else(|| {
            Status::not_found(format!(
                "no session `{id}` (never opened, ended, or closed after {} s idle)",
                self.settings.idle_timeout.as_secs()
            ))
        })
    }
}

#[tonic::async_trait]
impl PolicyGrpc for PolicyService {
    async fn start_session(
        &self,
        request: Request<pb::StartSessionRequest>,
    ) -> Result<Response<pb::StartSessionResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        self.expire();
        if self.sessions().len() >= self.settings.max_sessions {
            return Err(Status::resource_exhausted(format!(
                "{} sessions are open, the most this server allows (--max-sessions); end one or wait {} s for idle ones to close",
                self.settings.max_sessions,
                self.settings.idle_timeout.as_secs()
            )));
        }
        let target = request.into_inner().target;
        let engine = Arc::clone(&self.engine);
        let session = blocking(move || {
            let mut perceiver = engine.perceiver()?;
            if let Some(target) = target {
                let reference = engine.reference(target)?;
                perceiver
                    .similarity_mut()
                    .set_reference(&reference)
                    .map_err(|e| invalid("target", &e.to_string()))?;
            }
            Ok(Session {
                perceiver,
                memory: RepeatMemory::new(
                    engine.config.train.avoid_repeats,
                    engine.config.reward.no_effect != 0.0,
                ),
                last: None,
                steps: 0,
                rng: ChaCha8Rng::seed_from_u64(engine.config.eval.seed),
                last_used: Instant::now(),
            })
        })
        .await?;
        // Unique per process (a counter) and across restarts (the start time): a client
        // holding an id from an earlier process gets NOT_FOUND, not another's session.
        let id = format!(
            "{:016x}-{:08x}",
            self.incarnation,
            self.next_id.fetch_add(1, Ordering::Relaxed)
        );
        let mut sessions = self.sessions();
        // Checked again: other sessions may have opened while this one loaded.
        if sessions.len() >= self.settings.max_sessions {
            return Err(Status::resource_exhausted(format!(
                "{} sessions are open, the most this server allows (--max-sessions)",
                self.settings.max_sessions
            )));
        }
        sessions.insert(id.clone(), Arc::new(Mutex::new(session)));
        tracing::info!(session = %id, open = sessions.len(), "session started");
        Ok(Response::new(pb::StartSessionResponse { session_id: id }))
    }

    async fn step(
        &self,
        request: Request<pb::StepRequest>,
    ) -> Result<Response<pb::StepResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let request = request.into_inner();
        if request.alternatives > self.settings.max_alternatives {
            return Err(invalid(
                "alternatives",
                &format!(
                    "at most {} (--max-alternatives), got {}",
                    self.settings.max_alternatives, request.alternatives
                ),
            ));
        }
        let previous = pb::PreviousAction::try_from(request.previous)
            .map_err(|_| invalid("previous", &format!("unknown value {}", request.previous)))?;
        let session = self.session(&request.session_id)?;
        let engine = Arc::clone(&self.engine);
        let reply = blocking(move || {
            // Validated before the session is touched: a bad request changes nothing.
            let obs = engine.heightmap(request.observation, "observation")?;
            // A session being stepped is locked, so `expire` does not close it meanwhile.
            let mut session = session.lock().unwrap_or_else(PoisonError::into_inner);
            let reply = engine.step(
                &mut session,
                &obs,
                previous,
                request.alternatives as usize,
                request.include_maps,
            );
            session.last_used = Instant::now();
            reply
        })
        .await?;
        Ok(Response::new(reply))
    }

    async fn end_session(
        &self,
        request: Request<pb::EndSessionRequest>,
    ) -> Result<Response<pb::EndSessionResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let id = request.into_inner().session_id;
        let session = self.sessions().remove(&id).ok_or_else(|| {
            Status::not_found(format!(
                "no session `{id}` (never opened, ended, or closed when idle)"
            ))
        })?;
        let steps = session.lock().unwrap_or_else(PoisonError::into_inner).steps;
        tracing::info!(session = %id, steps, "session ended");
        Ok(Response::new(pb::EndSessionResponse { steps }))
    }

    async fn info(
        &self,
        request: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        self.expire();
        let open = self.sessions().len();
        Ok(Response::new(self.engine.info(&self.settings, open)))
    }
}

/// Runs `work` on a blocking thread (perception and the network are CPU work).
async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, Status> + Send + 'static,
) -> Result<T, Status> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| Status::internal(format!("the step's worker failed: {e}")))?
}

fn invalid(field: &str, why: &str) -> Status {
    Status::invalid_argument(format!("field `{field}`: {why}"))
}

fn internal(e: impl std::fmt::Display) -> Status {
    Status::internal(e.to_string())
}

/// A wire heightmap on `workspace`'s grid.
fn heightmap_of(
    h: pb::Heightmap,
    workspace: &WorkspaceConfig,
    field: &str,
) -> Result<Heightmap, Status> {
    let side = workspace.resolution_px;
    if h.side as usize != side {
        return Err(invalid(
            &format!("{field}.side"),
            &format!(
                "this policy's heightmap is {side}×{side} pixels (Info.side), got {}",
                h.side
            ),
        ));
    }
    let pixels = side * side;
    if h.rgb.len() != 3 * pixels {
        return Err(invalid(
            &format!("{field}.rgb"),
            &format!(
                "{} bytes for {side}×{side} RGB pixels, expected {}",
                h.rgb.len(),
                3 * pixels
            ),
        ));
    }
    if h.height_m.len() != 4 * pixels {
        return Err(invalid(
            &format!("{field}.height_m"),
            &format!(
                "{} bytes for {side}×{side} float32 heights, expected {}",
                h.height_m.len(),
                4 * pixels
            ),
        ));
    }
    let height = le_f32s(&h.height_m);
    if let Some(i) = height.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            &format!("{field}.height_m"),
            &format!("pixel {i} is not finite ({})", height[i]),
        ));
    }
    Ok(Heightmap {
        resolution: side,
        rgb: h.rgb.to_vec(),
        height,
        instance: vec![0; pixels],
    })
}

/// Largest frame side accepted, pixels (a 4K sensor is 3840 wide).
const MAX_FRAME_SIDE: u32 = 8192;

/// A wire RGB-D frame (validated further by [`RgbdFrame::validate`] in `reproject`).
fn frame_of(f: pb::RgbdFrame, field: &str) -> Result<RgbdFrame, Status> {
    let k = f
        .intrinsics
        .ok_or_else(|| invalid(&format!("{field}.intrinsics"), "missing"))?;
    if k.width == 0 || k.height == 0 || k.width > MAX_FRAME_SIDE || k.height > MAX_FRAME_SIDE {
        return Err(invalid(
            &format!("{field}.intrinsics"),
            &format!(
                "{}×{} pixels: each side must be 1..={MAX_FRAME_SIDE}",
                k.width, k.height
            ),
        ));
    }
    let pixels = k.width as usize * k.height as usize;
    let pose = f
        .pose
        .ok_or_else(|| invalid(&format!("{field}.pose"), "missing"))?;
    let rotation: [f64; 9] = pose.rotation.as_slice().try_into().map_err(|_| {
        invalid(
            &format!("{field}.pose.rotation"),
            &format!(
                "9 values (row-major 3×3) expected, got {}",
                pose.rotation.len()
            ),
        )
    })?;
    let translation: [f64; 3] = pose.translation_m.as_slice().try_into().map_err(|_| {
        invalid(
            &format!("{field}.pose.translation_m"),
            &format!("3 values expected, got {}", pose.translation_m.len()),
        )
    })?;
    let depth = match pb::DepthEncoding::try_from(f.depth_encoding) {
        Ok(pb::DepthEncoding::F32M) => {
            check_len(
                &f.depth,
                4 * pixels,
                &format!("{field}.depth"),
                "float32 depths",
            )?;
            le_f32s(&f.depth)
        }
        Ok(pb::DepthEncoding::U16) => {
            check_len(
                &f.depth,
                2 * pixels,
                &format!("{field}.depth"),
                "uint16 depths",
            )?;
            let unit = if f.depth_unit_m == 0.0 {
                0.001
            } else {
                f.depth_unit_m
            };
            if !(unit.is_finite() && unit > 0.0 && unit <= 1.0) {
                return Err(invalid(
                    &format!("{field}.depth_unit_m"),
                    &format!("must be in (0, 1] metres (or 0 for 0.001), got {unit}"),
                ));
            }
            f.depth
                .chunks_exact(2)
                .map(|b| (f64::from(u16::from_le_bytes([b[0], b[1]])) * unit) as f32)
                .collect()
        }
        _ => {
            return Err(invalid(
                &format!("{field}.depth_encoding"),
                "DEPTH_ENCODING_F32_M or DEPTH_ENCODING_U16",
            ));
        }
    };
    check_len(&f.rgb, 3 * pixels, &format!("{field}.rgb"), "RGB pixels")?;
    let as_f32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    let r = as_f32(&rotation);
    let t = as_f32(&translation);
    Ok(RgbdFrame {
        intrinsics: CameraIntrinsics {
            width: k.width as usize,
            height: k.height as usize,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
        },
        pose: CameraPose {
            rotation: [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]],
            translation_m: [t[0], t[1], t[2]],
        },
        rgb: f.rgb.to_vec(),
        depth,
    })
}

/// Little-endian IEEE 754 floats (a trailing partial value is ignored: lengths are checked
/// before).
fn le_f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn check_len(bytes: &[u8], expected: usize, field: &str, what: &str) -> Result<(), Status> {
    if bytes.len() == expected {
        Ok(())
    } else {
        Err(invalid(
            field,
            &format!(
                "{} bytes, expected {expected} ({what} of the intrinsics' size)",
                bytes.len()
            ),
        ))
    }
}

/// The Q-maps (one 16-bit greyscale PNG per rotation over the common value range) and the
/// S and F channels (8-bit).
fn maps_images(perceived: &Perceived, maps: &Tensor) -> Result<Vec<pb::Image>, Status> {
    let size = maps.size();
    let (rotations, grid) = (size[0] as usize, size[1] as usize);
    let values = Vec::<f32>::try_from(maps.flatten(0, -1)).map_err(internal)?;
    let (min, max) = values
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let span = (max - min).max(f32::MIN_POSITIVE);
    let mut images = Vec::with_capacity(rotations + 2);
    for r in 0..rotations {
        let pixels: Vec<u8> = values[r * grid * grid..(r + 1) * grid * grid]
            .iter()
            .flat_map(|&v| (((v - min) / span * 65535.0).round() as u16).to_be_bytes())
            .collect();
        images.push(pb::Image {
            name: format!("qmap-{r}"),
            png: encode_png(grid, png::BitDepth::Sixteen, &pixels)?.into(),
            min,
            max,
        });
    }
    let side = perceived.stored.width as usize;
    for (name, channel) in [
        ("similarity", &perceived.stored.similarity),
        ("fixture", &perceived.stored.fixture),
    ] {
        images.push(pb::Image {
            name: name.into(),
            png: encode_png(side, png::BitDepth::Eight, channel)?.into(),
            min: 0.0,
            max: 1.0,
        });
    }
    Ok(images)
}

fn encode_png(side: usize, depth: png::BitDepth, pixels: &[u8]) -> Result<Vec<u8>, Status> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, side as u32, side as u32);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(depth);
    let mut writer = encoder.write_header().map_err(internal)?;
    writer.write_image_data(pixels).map_err(internal)?;
    writer.finish().map_err(internal)?;
    Ok(out)
}

/// Why the server stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The reflection service could not be built.
    #[error("cannot build gRPC reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// The TLS settings cannot be served.
    #[error("TLS: {0}")]
    Tls(#[from] fa_ddqn_replay::TlsError),
    /// The transport failed.
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// Serves `service` (with health and reflection) on `listener` until `shutdown` completes.
pub async fn serve(
    service: PolicyService,
    listener: TcpListener,
    tls: Option<&Tls>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let max = service.settings.max_message_bytes;
    let authenticated = service.tokens.required();
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<PolicyServer<PolicyService>>().await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(fa_ddqn_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let addr = listener.local_addr().ok();
    tracing::info!(addr = ?addr, authenticated, tls = tls_mode(tls), "policy service listening");
    server_builder(tls)?
        .add_service(health_service)
        .add_service(reflection)
        .add_service(
            PolicyServer::new(service)
                .max_decoding_message_size(max)
                .max_encoding_message_size(max),
        )
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            async move {
                shutdown.await;
                health
                    .set_not_serving::<PolicyServer<PolicyService>>()
                    .await;
            },
        )
        .await?;
    Ok(())
}

/// A client's side of the wire: the simulator's images and actions as `Policy` messages, for
/// clients in Rust that drive the simulator through the service (the closed-loop test,
/// [`crate::bench::policy_service_steps`]).
pub mod wire {
    use fa_ddqn_proto::policy::v1 as pb;
    use fa_ddqn_sim::{Action, Heightmap, RgbdFrame};

    /// An orthographic heightmap as an observation (heights as little-endian f32 metres).
    pub fn heightmap(obs: &Heightmap) -> pb::Observation {
        pb::Observation {
            view: Some(pb::observation::View::Heightmap(pb::Heightmap {
                side: obs.resolution as u32,
                rgb: obs.rgb.clone().into(),
                height_m: f32_le(&obs.height).into(),
            })),
        }
    }

    /// A camera frame with its intrinsics and pose as an observation (depth as f32 metres).
    pub fn frame(frame: &RgbdFrame) -> pb::Observation {
        let k = &frame.intrinsics;
        let r = &frame.pose.rotation;
        pb::Observation {
            view: Some(pb::observation::View::Frame(pb::RgbdFrame {
                intrinsics: Some(pb::CameraIntrinsics {
                    width: k.width as u32,
                    height: k.height as u32,
                    fx: f64::from(k.fx),
                    fy: f64::from(k.fy),
                    cx: f64::from(k.cx),
                    cy: f64::from(k.cy),
                }),
                pose: Some(pb::CameraPose {
                    rotation: r.iter().flatten().map(|&v| f64::from(v)).collect(),
                    translation_m: frame
                        .pose
                        .translation_m
                        .iter()
                        .map(|&v| f64::from(v))
                        .collect(),
                }),
                rgb: frame.rgb.clone().into(),
                depth: f32_le(&frame.depth).into(),
                depth_encoding: pb::DepthEncoding::F32M.into(),
                depth_unit_m: 0.0,
            })),
        }
    }

    /// Little-endian f32 bytes, the wire's layout of heights and depths.
    fn f32_le(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// The simulator action of a returned push (its end point is the action's pixel
    /// centre); `None` when the reply carries no end point.
    pub fn action(push: &pb::Push) -> Option<Action> {
        let end = push.end?;
        Some(Action {
            x: end.x as f32,
            y: end.y as f32,
            phi: push.phi as f32,
        })
    }

    /// A `Step` request without alternatives or maps.
    pub fn step_request(
        session: &str,
        obs: pb::Observation,
        previous: pb::PreviousAction,
    ) -> pb::StepRequest {
        pb::StepRequest {
            session_id: session.into(),
            observation: Some(obs),
            previous: previous.into(),
            alternatives: 0,
            include_maps: false,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_config_that_reads_the_simulators_ground_truth_is_refused_at_start() {
        let mut config = RunConfig::default();
        config.perception.segmenter = fa_ddqn_perception::SegmenterKind::Oracle;
        // Refused before any file is read: the checkpoint need not exist.
        let missing = Path::new("no-such-checkpoint");
        let refused = |config: RunConfig| match PolicyEngine::load(config, System::FaDdqn, missing)
        {
            Ok(_) => panic!("a config reading ground truth was accepted"),
            Err(e) => e,
        };
        let err = refused(config.clone());
        assert!(matches!(err, EngineError::OracleSegmenter), "{err}");
        config.perception.segmenter = fa_ddqn_perception::SegmenterKind::Classical;
        config.perception.fixture_likelihood = fa_ddqn_perception::FixtureSource::Oracle;
        let err = refused(config);
        assert!(matches!(err, EngineError::OracleFixture), "{err}");
        assert!(err.to_string().contains("fixture_likelihood"), "{err}");
    }
}
