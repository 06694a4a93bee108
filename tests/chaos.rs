//! Chaos: a cluster on 127.0.0.1 (replay server, learner, one actor, each its own process)
//! whose roles are killed with SIGKILL at random moments, one after another, and restarted
//! as a supervisor (Compose's `restart: always`, a Kubernetes Deployment) would: the replay
//! with `--resume-if-present`, the learner with `--resume-if-present`, the actor as it was.
//! After every kill the cluster must heal — all three roles running, the actor's inserts
//! acknowledged again, the learner's update count past where it stood — and a killed replay
//! may lose no more than the inserts acknowledged during one checkpoint interval (and the
//! writing of the checkpoints around it).
//!
//! The accounting is exact, not estimated: the actor writes a row of `actors/actor-0.csv`
//! only after the replay acknowledged the step's transition, with the key it was stored under
//! (keys are consecutive), and a restored replay logs the key its next insert gets; an
//! acknowledged item of the killed replay is lost exactly when its key is at or past that.
//!
//! CI runs 6 kills (each role twice). The README's figures come from a longer run:
//!
//! ```text
//! FA_DDQN_CHAOS_KILLS=30 FA_DDQN_CHAOS_SEED=1 cargo test --release --locked --test chaos -- --nocapture
//! ```

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::fs;
use std::time::{Duration, Instant};

use common::roles::{PATIENCE, Roles};
use rand::seq::SliceRandom as _;
use rand::{Rng as _, SeedableRng as _};

/// The replay's checkpoint interval in this test (`--checkpoint-interval-s`).
const INTERVAL_S: u64 = 2;
/// How often the supervisor looks at the run's files.
const TICK: Duration = Duration::from_millis(100);
/// How long after a replay's SIGKILL the actor's rows are counted: long enough for a row
/// whose acknowledgement came just before the kill to be written (no acknowledgement can
/// come after it).
const SETTLE: Duration = Duration::from_millis(500);

/// `name` from the environment as a number, or `default`.
fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name).map_or(default, |v| {
        v.parse()
            .unwrap_or_else(|_| panic!("{name}={v} is not a number"))
    })
}

/// The values of `field` (`field=value`) on the lines of `log` that hold `message`.
fn log_values(log: &str, message: &str, field: &str) -> Vec<f64> {
    let key = format!(" {field}=");
    log.lines()
        .filter(|line| line.contains(message))
        .filter_map(|line| {
            let at = line.find(&key)? + key.len();
            let value: String = line[at..]
                .chars()
                .take_while(|c| !c.is_whitespace())
                .collect();
            value.trim_matches('"').parse().ok()
        })
        .collect()
}

/// The `column` values of the complete rows (ending in a line break) of the CSV at `path`
/// (none when it does not exist yet).
fn complete_column(path: &std::path::Path, column: &str) -> Vec<String> {
    let Ok(text) = fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut lines = text.split_inclusive('\n').filter(|l| l.ends_with('\n'));
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let index = header
        .trim_end()
        .split(',')
        .position(|c| c == column)
        .unwrap_or_else(|| panic!("{} has no column {column}", path.display()));
    lines
        .map(|line| {
            line.trim_end()
                .split(',')
                .nth(index)
                .unwrap_or_else(|| panic!("{}: short row `{line}`", path.display()))
                .to_owned()
        })
        .collect()
}

/// What the supervisor sees of the cluster, sampled every [`TICK`].
struct Watch {
    /// The replay key of each acknowledged actor step, in order.
    keys: Vec<u64>,
    /// The learner's highest update in `metrics.csv`.
    updates: u64,
    /// (when, acknowledged steps then).
    history: Vec<(Instant, usize)>,
}

impl Watch {
    fn new() -> Self {
        Self {
            keys: Vec::new(),
            updates: 0,
            history: Vec::new(),
        }
    }

    /// Reads the run's files; fails with every log when a role died by itself.
    fn tick(&mut self, roles: &mut Roles) {
        let run = roles.run_dir();
        self.keys = complete_column(&run.join("actors").join("actor-0.csv"), "key")
            .iter()
            .map(|k| k.parse().unwrap_or_else(|_| panic!("actor row key `{k}`")))
            .collect();
        self.updates = complete_column(&run.join("metrics.csv"), "update")
            .iter()
            .filter_map(|u| u.parse().ok())
            .max()
            .unwrap_or(0);
        self.history.push((Instant::now(), self.keys.len()));
        for role in ["replay", "learner", "actor-0"] {
            if !roles.running(role) {
                panic!("{role} exited by itself\n{}", roles.logs());
            }
        }
    }

    /// Watches for `duration`.
    fn sleep(&mut self, roles: &mut Roles, duration: Duration) {
        let until = Instant::now() + duration;
        while Instant::now() < until {
            std::thread::sleep(TICK);
            self.tick(roles);
        }
    }

    /// Watches until `done`, failing with every log after [`PATIENCE`]; how long it took.
    fn until(&mut self, roles: &mut Roles, what: &str, done: impl Fn(&Self) -> bool) -> Duration {
        let began = Instant::now();
        loop {
            self.tick(roles);
            if done(self) {
                return began.elapsed();
            }
            assert!(
                began.elapsed() < PATIENCE,
                "timed out waiting for {what}\n{}",
                roles.logs()
            );
            std::thread::sleep(TICK);
        }
    }

    /// Acknowledged steps at `when` (by the last sample at or before it).
    fn acknowledged_at(&self, when: Instant) -> usize {
        self.history
            .iter()
            .take_while(|(t, _)| *t <= when)
            .last()
            .map_or(0, |(_, n)| *n)
    }
}

/// What one SIGKILL of the replay cost.
#[derive(Debug)]
struct ReplayKill {
    /// Items its incarnation acknowledged.
    acknowledged: usize,
    /// Items its successor restored from the newest checkpoint (of all incarnations).
    restored: u64,
    /// Of the acknowledged, those not restored.
    lost: usize,
    /// The bound: items acknowledged, before the kill, in the checkpoint interval plus the
    /// longest checkpoint write (from the newest one's snapshot) plus the write under way
    /// (the longest, or the slowest rate per item times the items held, if more).
    bound: usize,
}

#[test]
fn roles_killed_at_random_moments_heal_and_a_killed_replay_loses_at_most_one_checkpoint_interval() {
    let kills = env_or("FA_DDQN_CHAOS_KILLS", 6) as usize;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(env_or("FA_DDQN_CHAOS_SEED", 1));
    let began = Instant::now();
    // Runs until stopped; learner checkpoints every 20 updates.
    let mut roles = Roles::edited(
        1_000_000,
        &[("checkpoint_every = 5", "checkpoint_every = 20")],
    );
    let interval = INTERVAL_S.to_string();
    let replay_flags = ["--checkpoint-interval-s", &interval, "--resume-if-present"];
    roles.replay_with(&replay_flags);
    roles.spawn("learner", &["learner", "--resume-if-present"]);
    roles.spawn("actor-0", &["actor", "--id", "0"]);
    let mut watch = Watch::new();
    watch.until(&mut roles, "the cluster's first steps and updates", |w| {
        w.keys.len() >= 3 && w.updates >= 1
    });

    // Each role as often as the others, in random order, after random pauses.
    let mut order = Vec::new();
    while order.len() < kills {
        let mut round = ["replay", "learner", "actor-0"];
        round.shuffle(&mut rng);
        order.extend(round);
    }
    order.truncate(kills);
    let mut lifetime_start = 0; // the first actor row acknowledged by the replay alive now
    let (mut replay_kills, mut heal_times) = (Vec::new(), Vec::new());
    let mut resumed_at = Vec::new();
    for role in order {
        let pause = Duration::from_millis(rng.random_range(200..3000));
        watch.sleep(&mut roles, pause);
        watch.tick(&mut roles);
        let (steps, updates) = (watch.keys.len(), watch.updates);
        let killed_at = Instant::now();
        assert!(
            !roles.signal(role, "KILL").success(),
            "{role} was not killed"
        );
        match role {
            "replay" => {
                std::thread::sleep(SETTLE);
                let previous = fs::read_to_string(roles.log("replay")).unwrap();
                roles.replay_with(&replay_flags);
                watch.tick(&mut roles);
                let acknowledged = &watch.keys[lifetime_start..];
                let restart = || {
                    let log = fs::read_to_string(roles.log("replay")).unwrap();
                    log[previous.len()..].to_owned()
                };
                roles.wait_for("the replay to listen again", PATIENCE, |_| {
                    restart().contains("replay server listening")
                });
                let restart = restart();
                let next_key = log_values(&restart, "table restored", "next_key")
                    .first()
                    .map_or(1, |k| *k as u64);
                let restored = log_values(&restart, "table restored", "items")
                    .first()
                    .map_or(0, |n| *n as u64);
                let written = log_values(&previous, "replay checkpoint written", "seconds");
                let written_items = log_values(&previous, "replay checkpoint written", "items");
                let longest_write = written.iter().copied().fold(0.0, f64::max);
                let lost = acknowledged.iter().filter(|&&k| k >= next_key).count();
                // The write under way at the kill holds more items than any finished one (the
                // table grows): at the slowest rate per item seen, for the items held then.
                let per_item = written
                    .iter()
                    .zip(&written_items)
                    .map(|(seconds, items)| seconds / items.max(1.0))
                    .fold(0.0, f64::max);
                let next_write = longest_write.max(per_item * (restored as usize + lost) as f64);
                let window =
                    Duration::from_secs_f64(INTERVAL_S as f64 + longest_write + next_write) + TICK;
                let before = watch
                    .acknowledged_at(killed_at - window)
                    .max(lifetime_start);
                let kill = ReplayKill {
                    acknowledged: acknowledged.len(),
                    restored,
                    lost,
                    bound: watch.keys.len() - before,
                };
                assert!(
                    kill.lost <= kill.bound,
                    "a killed replay lost more than one checkpoint interval's inserts: {kill:?}\n{}",
                    roles.logs()
                );
                lifetime_start = watch.keys.len();
                replay_kills.push(kill);
            }
            "learner" => roles.spawn("learner", &["learner", "--resume-if-present"]),
            _ => roles.spawn("actor-0", &["actor", "--id", "0"]),
        }
        // Healed: inserts acknowledged again and the learner past where it stood.
        let took = watch.until(
            &mut roles,
            &format!("the cluster to heal after killing {role}"),
            |w| w.keys.len() >= steps.max(lifetime_start) + 2 && w.updates > updates,
        );
        if role == "learner" {
            let log = fs::read_to_string(roles.log("learner")).unwrap();
            resumed_at.push(
                log_values(&log, "learner resumed", "updates")
                    .last()
                    .copied(),
            );
        }
        heal_times.push((role, took));
    }

    let lost: usize = replay_kills.iter().map(|k| k.lost).sum();
    let bound: usize = replay_kills.iter().map(|k| k.bound).sum();
    let acknowledged = watch.keys.len();
    let longest_heal = heal_times.iter().map(|(_, t)| *t).max().unwrap_or_default();
    eprintln!(
        "chaos: {kills} kills ({} replay, {} learner, {} actor) in {:.0} s, all healed (longest {:.1} s); \
         {acknowledged} inserts acknowledged, {lost} lost to replay kills against a bound of {bound} \
         (checkpoint interval {INTERVAL_S} s); learner resumed at updates {resumed_at:?}, reached {}",
        replay_kills.len(),
        heal_times.iter().filter(|(r, _)| *r == "learner").count(),
        heal_times.iter().filter(|(r, _)| *r == "actor-0").count(),
        began.elapsed().as_secs_f64(),
        longest_heal.as_secs_f64(),
        watch.updates,
    );
    for (i, kill) in replay_kills.iter().enumerate() {
        eprintln!(
            "chaos: replay kill {}: {} acknowledged by it, {} lost (bound {}), {} items restored by its successor",
            i + 1,
            kill.acknowledged,
            kill.lost,
            kill.bound,
            kill.restored
        );
    }
    // Stopped the way an operator stops it: every role exits cleanly on SIGTERM.
    for role in ["actor-0", "learner", "replay"] {
        let status = roles.signal(role, "TERM");
        assert!(
            status.success(),
            "{role} exited {status} on SIGTERM\n{}",
            roles.logs()
        );
    }
}
