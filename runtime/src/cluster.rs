//! `fa-ddqn train --actors N`: the replay server, the learner and N actors as separate
//! processes on loopback, started and stopped together. The run directory gains
//! `logs/<role>.log` (each process's output), `replay/` (the replay's checkpoints) and,
//! while it runs, `replay.sock` (the replay's Unix socket, which the learner and actors
//! dial: `distributed.cluster_unix_socket`); the rest is the learner's and the actors' (see
//! their modules).
//!
//! The learner ends the run when its updates are done; the actors and then the replay are
//! sent SIGTERM (actors flush, the replay writes a final checkpoint) and waited for. A role
//! that fails ends the run: the others are stopped and the error names the role and its log.

use std::fs;
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use fa_ddqn_training::IoContext as _;
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::config::Transport;
use fa_ddqn_training::run_dir::prepare_run_dir;

use crate::error::{Result, RuntimeError};

/// How long a role may take to exit after SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(60);

/// Settings of a local cluster.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterSettings {
    /// Actor processes.
    pub actors: u32,
    /// The `fa-ddqn` executable the roles run.
    pub executable: PathBuf,
    /// Continue the run directory's learner (`--resume`) and replay checkpoints.
    pub resume: bool,
}

/// What a finished cluster did.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// The file the roles were started with.
    pub config: PathBuf,
    /// Whether it stopped early on request.
    pub interrupted: bool,
}

/// One role's process.
struct Role {
    name: String,
    executable: PathBuf,
    child: Child,
    log: PathBuf,
    status: Option<ExitStatus>,
}

impl Role {
    fn spawn(name: &str, executable: &Path, args: &[String], logs: &Path) -> Result<Self> {
        let log = logs.join(format!("{name}.log"));
        let file = fs::File::create(&log).io("create", &log)?;
        let process = |action: &'static str| {
            move |source| RuntimeError::Process {
                action,
                role: name.to_owned(),
                executable: executable.to_owned(),
                source,
            }
        };
        let child = Command::new(executable)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone().io("open", &log)?)
            .stderr(file)
            .spawn()
            .map_err(process("start"))?;
        tracing::info!(role = name, pid = child.id(), log = %log.display(), "started");
        Ok(Self {
            name: name.to_owned(),
            executable: executable.to_owned(),
            child,
            log,
            status: None,
        })
    }

    /// The exit status, once it has exited.
    fn poll(&mut self) -> Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.child.try_wait().map_err(|e| self.failed("watch", e))?;
        }
        Ok(self.status)
    }

    fn terminate(&mut self) {
        if self.status.is_none()
            && let Ok(pid) = i32::try_from(self.child.id())
        {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
    }

    /// Waits for the exit after [`terminate`](Self::terminate), killing it after the grace.
    fn wait(&mut self) -> Result<ExitStatus> {
        let began = Instant::now();
        loop {
            if let Some(status) = self.poll()? {
                return Ok(status);
            }
            if began.elapsed() > STOP_GRACE {
                tracing::warn!(role = %self.name, "did not stop in time; killing it");
                let _ = self.child.kill();
                let status = self.child.wait().map_err(|e| self.failed("stop", e))?;
                self.status = Some(status);
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// `source` as the error of `action` on this role.
    fn failed(&self, action: &'static str, source: std::io::Error) -> RuntimeError {
        RuntimeError::Process {
            action,
            role: self.name.clone(),
            executable: self.executable.clone(),
            source,
        }
    }

    /// The last lines of its log, for error messages.
    fn log_tail(&self) -> String {
        let text = fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(12)..].join("\n")
    }
}

/// A free TCP port on loopback (bound and released; the role binds it right after).
fn free_loopback_port() -> Result<u16> {
    let any = SocketAddr::from(([127, 0, 0, 1], 0));
    TcpListener::bind(any)
        .and_then(|listener| listener.local_addr())
        .map(|addr| addr.port())
        .map_err(|source| RuntimeError::Listen {
            what: "",
            addr: any,
            source,
        })
}

/// Runs the cluster until the learner is done or `stop` is raised.
pub fn run_cluster(
    config: &RunConfig,
    settings: &ClusterSettings,
    stop: &AtomicBool,
) -> Result<ClusterSummary> {
    if settings.actors == 0 {
        return Err(RuntimeError::Refused(
            "a cluster needs at least one actor (--actors 0 is the embedded mode)".into(),
        ));
    }
    let run_dir = config.train.run_dir.clone();
    let resolved = resolve(config, settings)?;
    let mut roles = Roles::spawn(&resolved, settings)?;
    let ending = roles.watch(stop)?;
    roles.stop_and_report(&ending)?;
    Ok(ClusterSummary {
        run_dir,
        config: resolved.config_path,
        interrupted: matches!(ending, Ending::Interrupted),
    })
}

/// The config the roles are started with, written into the run directory.
struct Resolved {
    config: RunConfig,
    config_path: PathBuf,
    replay_port: u16,
    /// The replay's Unix socket, which the learner and actors dial, when it has one.
    replay_socket: Option<PathBuf>,
}

/// Prepares the run directory and resolves what the roles must agree on: the thread count
/// per role, the loopback ports; writes it to `<run_dir>/config.toml`. Ψ_T's weights are the
/// learner's to train (before its first publication, from the run's seed, as the embedded
/// loop does); actors load them once they have the first weights.
fn resolve(config: &RunConfig, settings: &ClusterSettings) -> Result<Resolved> {
    let run_dir = config.train.run_dir.clone();
    let mut config = config.clone();
    prepare_run_dir(&config)?;
    // Several libtorch processes on one machine: each spinning on all cores starves the
    // others (measured with `bench-cluster`), so unless the config fixes a count the cores
    // are shared out among the learner and the actors.
    if config.train.threads == 0 {
        let cores = std::thread::available_parallelism().map_or(1, usize::from);
        config.train.threads = (cores / (settings.actors as usize + 1)).max(1);
    }
    let replay_port = free_loopback_port()?;
    let learner_port = free_loopback_port()?;
    let replay_socket = replay_socket(&config);
    let d = &mut config.distributed;
    if let Some(apex) = &mut d.apex_epsilon {
        apex.actors = settings.actors;
    }
    d.replay = match &replay_socket {
        Some(path) => fa_ddqn_replay::unix_address(path),
        None => format!("http://127.0.0.1:{replay_port}"),
    };
    d.learner = format!("http://127.0.0.1:{learner_port}");
    d.learner_listen = SocketAddr::from(([127, 0, 0, 1], learner_port));
    let config_path = run_dir.join("config.toml");
    config.write_resolved(&config_path)?;
    Ok(Resolved {
        config,
        config_path,
        replay_port,
        replay_socket,
    })
}

/// Where the cluster's replay serves a Unix socket for its learner and actors
/// (`distributed.cluster_unix_socket`): `<run_dir>/replay.sock`, unless the roles speak TLS
/// (a socket carries none), actors push through shared memory (its service is named after
/// the TCP port) or the path is too long for a socket.
fn replay_socket(config: &RunConfig) -> Option<PathBuf> {
    let d = &config.distributed;
    if !d.cluster_unix_socket || d.transport != Transport::Grpc || config.tls.enabled() {
        return None;
    }
    let path = config.train.run_dir.join("replay.sock");
    if path.as_os_str().len() > fa_ddqn_replay::UNIX_SOCKET_PATH_MAX {
        tracing::warn!(
            path = %path.display(),
            max = fa_ddqn_replay::UNIX_SOCKET_PATH_MAX,
            "the run directory's path is too long for the replay's Unix socket: the roles \
             dial its TCP port"
        );
        return None;
    }
    Some(path)
}

/// How the watch over the roles ended.
enum Ending {
    /// The learner finished its updates.
    Done,
    /// `stop` was raised.
    Interrupted,
    /// A role failed: its description (name first) for the error.
    Failed(String),
}

/// The processes of one cluster.
struct Roles {
    replay: Role,
    learner: Role,
    actors: Vec<Role>,
}

impl Roles {
    /// Starts the replay server, the learner and the actors, each logging to
    /// `<run_dir>/logs/<role>.log`.
    fn spawn(resolved: &Resolved, settings: &ClusterSettings) -> Result<Self> {
        let run_dir = &resolved.config.train.run_dir;
        let logs = run_dir.join("logs");
        fs::create_dir_all(&logs).io("create", &logs)?;
        let exe = &settings.executable;
        let with_config = |args: &[&str]| -> Vec<String> {
            let mut all: Vec<String> = args.iter().map(|a| (*a).to_owned()).collect();
            all.push("--config".into());
            all.push(resolved.config_path.display().to_string());
            all
        };
        let replay_dir = run_dir.join("replay");
        let mut replay_args = with_config(&["replay", "serve"]);
        replay_args.extend([
            "--listen".into(),
            format!("127.0.0.1:{}", resolved.replay_port),
            "--checkpoint-dir".into(),
            replay_dir.display().to_string(),
        ]);
        if let Some(socket) = &resolved.replay_socket {
            replay_args.extend(["--unix-socket".into(), socket.display().to_string()]);
        }
        if settings.resume && replay_dir.exists() {
            replay_args.extend(["--restore".into(), replay_dir.display().to_string()]);
        }
        if resolved.config.distributed.transport == Transport::Shm {
            replay_args.push("--shm".into());
        }
        let replay = Role::spawn("replay", exe, &replay_args, &logs)?;
        let mut learner_args = with_config(&["learner"]);
        if settings.resume {
            learner_args.push("--resume".into());
        }
        let learner = Role::spawn("learner", exe, &learner_args, &logs)?;
        let actors = (0..settings.actors)
            .map(|id| {
                let args = with_config(&["actor", "--id", &id.to_string()]);
                Role::spawn(&format!("actor-{id}"), exe, &args, &logs)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            replay,
            learner,
            actors,
        })
    }

    /// Polls the roles until the learner exits, one of them fails or `stop` is raised.
    fn watch(&mut self, stop: &AtomicBool) -> Result<Ending> {
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(Ending::Interrupted);
            }
            if let Some(status) = self.learner.poll()? {
                return Ok(if status.success() {
                    Ending::Done
                } else {
                    Ending::Failed(self.learner.name.clone())
                });
            }
            if let Some(status) = self.replay.poll()? {
                return Ok(Ending::Failed(format!(
                    "{} (exited {status} before the learner)",
                    self.replay.name
                )));
            }
            for actor in &mut self.actors {
                if let Some(status) = actor.poll()?
                    && !status.success()
                {
                    return Ok(Ending::Failed(actor.name.clone()));
                }
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Stops every role, in the order actors (they flush), learner (it checkpoints),
    /// replay (its final checkpoint holds everything the others sent), and turns a failed
    /// role or a bad exit into an error that shows the role's log.
    fn stop_and_report(&mut self, ending: &Ending) -> Result<()> {
        for actor in &mut self.actors {
            actor.terminate();
        }
        for actor in &mut self.actors {
            actor.wait()?;
        }
        self.learner.terminate();
        let learner_status = self.learner.wait()?;
        self.replay.terminate();
        let replay_status = self.replay.wait()?;
        if let Ending::Failed(role) = ending {
            let tail = [&self.learner, &self.replay]
                .into_iter()
                .chain(self.actors.iter())
                .find(|r| role.starts_with(&r.name))
                .map(|r| {
                    format!(
                        "\n--- last lines of {} ---\n{}",
                        r.log.display(),
                        r.log_tail()
                    )
                })
                .unwrap_or_default();
            return Err(RuntimeError::Refused(format!(
                "the cluster's {role} failed{tail}"
            )));
        }
        if !learner_status.success() {
            return Err(RuntimeError::Refused(format!(
                "the learner exited {learner_status}; see `{}`\n{}",
                self.learner.log.display(),
                self.learner.log_tail()
            )));
        }
        if !replay_status.success() {
            return Err(RuntimeError::Refused(format!(
                "the replay server exited {replay_status}; see `{}`",
                self.replay.log.display()
            )));
        }
        Ok(())
    }
}
