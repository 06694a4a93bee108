//! A prioritized replay table: proportional sampling (priority^α) with importance weights
//! (β), FIFO eviction by capacity and byte budget, optional `max_times_sampled`, priority
//! updates by key, and a rate limiter whose blocked calls wait with a timeout and are
//! counted in the table's info.
//!
//! All methods take `&self`; one mutex guards the state and a condition variable wakes
//! blocked callers. Sampled transitions are shared (`Arc`), not copied. Each item keeps its
//! transition's wire encoding too, in the buffer its planes are slices of, for a server to send
//! as it is (`sample_encoded`).

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use bytes::Bytes;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use fa_ddqn_check::{InvalidField, at_least, in_range, non_negative, require};
use fa_ddqn_experience::{ItemInfo, SampledItem, Transition, TransitionShape};

use crate::error::{ConfigError, ReplayError};
use crate::rate_limiter::{LimiterCounters, RateLimiter, RateLimiterConfig};
use crate::sum_tree::SumTree;
use crate::transition::with_encoding;

/// Settings of one table (`[[replay.tables]]` in a config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    /// Table name, unique per server.
    pub name: String,
    /// Most items held; the oldest is evicted first.
    pub capacity: usize,
    /// Most bytes held (payloads and bookkeeping); the oldest items are evicted first.
    pub max_bytes: u64,
    /// Priority exponent α of proportional prioritization (0: uniform).
    pub alpha: f64,
    /// Importance-sampling exponent β.
    pub beta: f64,
    /// Items are removed after being sampled this many times (0: never).
    pub max_times_sampled: u32,
    /// What every transition must look like. Not read from config files: whoever builds
    /// the table derives it from the simulator that makes the transitions (the run config
    /// does, from `sim.workspace` and `sim.rotations`), so it cannot disagree with them.
    #[serde(skip)]
    pub shape: TransitionShape,
    /// A `shape` key as a config file gave it: read (the resolved configs of earlier versions
    /// wrote one), never written; the run config refuses one that disagrees with the
    /// simulator, so old run directories still load.
    #[serde(default, rename = "shape", skip_serializing)]
    pub shape_in_file: Option<TransitionShape>,
    /// The rate limiter.
    pub rate_limiter: RateLimiterConfig,
    /// Seed of the sampling random numbers.
    pub seed: u64,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            name: "transitions".to_owned(),
            capacity: 10_000,
            max_bytes: 4 << 30,
            alpha: 0.6,
            beta: 0.4,
            max_times_sampled: 0,
            shape: TransitionShape::default(),
            shape_in_file: None,
            rate_limiter: RateLimiterConfig::default(),
            seed: 0,
        }
    }
}

impl TableConfig {
    /// Checks every value, naming the table and the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check()
            .map_err(|invalid| ConfigError::in_table(&self.name, invalid))
    }

    fn check(&self) -> Result<(), InvalidField> {
        require(!self.name.is_empty(), "name", "must not be empty")?;
        at_least("capacity", self.capacity, 1)?;
        at_least("max_bytes", self.max_bytes, 1)?;
        non_negative("alpha", self.alpha)?;
        in_range("beta", self.beta, 0.0, 1.0)?;
        let s = &self.shape;
        require(
            s.height > 0 && s.width > 0 && s.rotations > 0,
            "shape",
            format!(
                "height, width and rotations must be at least 1, got {}x{}, {} rotations",
                s.height, s.width, s.rotations
            ),
        )?;
        self.rate_limiter.check()
    }
}

/// What a priority update did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct UpdateReport {
    /// Items whose priority changed.
    pub updated: usize,
    /// Keys the table does not hold (evicted or never inserted).
    pub unknown_keys: Vec<u64>,
}

/// Time spent by calls the rate limiter held back.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WaitStats {
    /// Inserts blocked right now.
    pub blocked_inserts: u32,
    /// Samples blocked right now.
    pub blocked_samples: u32,
    /// Total time inserts spent blocked.
    pub insert_wait: Duration,
    /// Total time samples spent blocked.
    pub sample_wait: Duration,
    /// Inserts that gave up.
    pub insert_timeouts: u64,
    /// Samples that gave up.
    pub sample_timeouts: u64,
}

/// A table's state for monitoring.
#[derive(Debug, Clone, PartialEq)]
pub struct TableInfo {
    /// The settings.
    pub config: TableConfig,
    /// Items held.
    pub size: usize,
    /// Bytes held.
    pub bytes: u64,
    /// Items inserted since creation (or reset).
    pub inserts: u64,
    /// Items handed out by `sample`.
    pub samples: u64,
    /// Items evicted (FIFO) or removed after `max_times_sampled`.
    pub evictions: u64,
    /// Sum of priority^α.
    pub priority_total: f64,
    /// Largest priority ever set.
    pub max_priority: f64,
    /// The rate limiter's counters.
    pub limiter: LimiterCounters,
    /// `inserts · samples_per_insert − samples`.
    pub limiter_diff: f64,
    /// `(samples_per_insert, min_size_to_sample, min_diff, max_diff)`.
    pub limiter_settings: (f64, u64, f64, f64),
    /// Blocked-call statistics.
    pub waits: WaitStats,
}

/// Everything needed to rebuild a table exactly: counters and items, oldest first.
#[derive(Debug, Clone)]
pub struct TableSnapshot {
    /// The key the next insert gets.
    pub next_key: u64,
    /// Inserts so far.
    pub inserts: u64,
    /// Samples so far.
    pub samples: u64,
    /// Evictions so far.
    pub evictions: u64,
    /// Rate-limiter counters.
    pub limiter: LimiterCounters,
    /// The items.
    pub items: Vec<(ItemInfo, Arc<Transition>)>,
}

/// Orders for listing items.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ItemOrder {
    /// Oldest first.
    Insertion,
    /// Highest priority first.
    Priority,
}

struct Item {
    info: ItemInfo,
    slot: usize,
    transition: Arc<Transition>,
    /// `transition` on the wire: the buffer its planes are slices of ([`with_encoding`]).
    encoded: Bytes,
}

struct State {
    items: BTreeMap<u64, Item>,
    slot_keys: Vec<Option<u64>>,
    free_slots: Vec<usize>,
    tree: SumTree,
    next_key: u64,
    bytes: u64,
    inserts: u64,
    samples: u64,
    evictions: u64,
    max_priority: f64,
    limiter: RateLimiter,
    waits: WaitStats,
    rng: ChaCha8Rng,
    closed: bool,
}

/// A prioritized replay table.
pub struct Table {
    config: TableConfig,
    state: Mutex<State>,
    changed: Condvar,
}

/// A batch of `n` can be drawn from `state` now: it holds items and the rate limiter allows it.
fn can_sample(state: &State, n: u64) -> bool {
    !state.items.is_empty() && state.limiter.can_sample(n)
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl Table {
    /// An empty table.
    pub fn new(config: TableConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let state = Self::empty_state(&config);
        Ok(Self {
            config,
            state: Mutex::new(state),
            changed: Condvar::new(),
        })
    }

    fn empty_state(config: &TableConfig) -> State {
        State {
            items: BTreeMap::new(),
            slot_keys: vec![None; config.capacity],
            free_slots: (0..config.capacity).rev().collect(),
            tree: SumTree::new(config.capacity),
            next_key: 1,
            bytes: 0,
            inserts: 0,
            samples: 0,
            evictions: 0,
            max_priority: 0.0,
            limiter: RateLimiter::new(&config.rate_limiter),
            waits: WaitStats::default(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            closed: false,
        }
    }

    /// The table's settings.
    pub fn config(&self) -> &TableConfig {
        &self.config
    }

    /// The table's name.
    pub fn name(&self) -> &str {
        &self.config.name
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave the state half-updated in a way that
        // matters more than losing the table, so keep serving.
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Waits until `ready` holds, at most `timeout`, accounting the wait.
    fn wait_until<'a>(
        &self,
        mut state: MutexGuard<'a, State>,
        timeout: Duration,
        operation: &'static str,
        ready: impl Fn(&State) -> bool,
    ) -> Result<MutexGuard<'a, State>, ReplayError> {
        if ready(&state) {
            return Ok(state);
        }
        let is_insert = operation == "insert";
        let started = Instant::now();
        let deadline = started + timeout;
        if is_insert {
            state.waits.blocked_inserts += 1;
        } else {
            state.waits.blocked_samples += 1;
        }
        let outcome = loop {
            if state.closed {
                break Err(ReplayError::Closed(self.config.name.clone()));
            }
            if ready(&state) {
                break Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                break Err(ReplayError::RateLimited {
                    operation,
                    table: self.config.name.clone(),
                    waited: now - started,
                });
            }
            state = self
                .changed
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        };
        let waited = started.elapsed();
        let w = &mut state.waits;
        if is_insert {
            w.blocked_inserts -= 1;
            w.insert_wait += waited;
            w.insert_timeouts += u64::from(matches!(outcome, Err(ReplayError::RateLimited { .. })));
        } else {
            w.blocked_samples -= 1;
            w.sample_wait += waited;
            w.sample_timeouts += u64::from(matches!(outcome, Err(ReplayError::RateLimited { .. })));
        }
        outcome.map(|()| state)
    }

    /// Inserts a validated transition with an initial `priority`, waiting up to `timeout`
    /// for the rate limiter. Evicts the oldest items to stay within capacity and bytes.
    pub fn insert(
        &self,
        transition: Transition,
        priority: f64,
        timeout: Duration,
    ) -> Result<u64, ReplayError> {
        self.insert_encoded(transition, None, priority, timeout)
    }

    /// [`Table::insert`] with the transition's wire encoding when the caller has it: the
    /// buffer its planes are slices of, kept as it is (otherwise the table encodes it).
    pub(crate) fn insert_encoded(
        &self,
        transition: Transition,
        encoded: Option<Bytes>,
        priority: f64,
        timeout: Duration,
    ) -> Result<u64, ReplayError> {
        non_negative("priority", priority)?;
        let bytes = transition.memory_bytes();
        if bytes > self.config.max_bytes {
            return Err(ReplayError::TooLarge {
                table: self.config.name.clone(),
                bytes,
                max_bytes: self.config.max_bytes,
            });
        }
        // Before the lock: the one copy of the planes into their wire encoding, if needed.
        let (transition, encoded) = match encoded {
            Some(encoded) => (transition, encoded),
            None => with_encoding(transition),
        };
        let state = self.lock();
        let mut state = self.wait_until(state, timeout, "insert", |s| s.limiter.can_insert())?;
        while state.items.len() >= self.config.capacity
            || state.bytes + bytes > self.config.max_bytes
        {
            let Some((&oldest, _)) = state.items.first_key_value() else {
                break;
            };
            self.remove_item(&mut state, oldest);
        }
        let key = state.next_key;
        state.next_key += 1;
        let Some(slot) = state.free_slots.pop() else {
            unreachable!("eviction above leaves a free slot");
        };
        state.slot_keys[slot] = Some(key);
        state.tree.set(slot, priority.powf(self.config.alpha));
        state.max_priority = state.max_priority.max(priority);
        state.bytes += bytes;
        state.inserts += 1;
        state.limiter.counters.inserts += 1;
        let info = ItemInfo {
            key,
            priority,
            times_sampled: 0,
            inserted_at_ms: now_ms(),
            bytes,
        };
        state.items.insert(
            key,
            Item {
                info,
                slot,
                transition: Arc::new(transition),
                encoded,
            },
        );
        drop(state);
        self.changed.notify_all();
        Ok(key)
    }

    /// Removes an item, counting it as deleted for the rate limiter.
    fn remove_item(&self, state: &mut State, key: u64) {
        if let Some(item) = state.items.remove(&key) {
            state.tree.clear(item.slot);
            state.slot_keys[item.slot] = None;
            state.free_slots.push(item.slot);
            state.bytes -= item.info.bytes;
            state.evictions += 1;
            state.limiter.counters.deletes += 1;
        }
    }

    /// Draws `batch_size` items (with replacement) in proportion to priority^α, waiting up
    /// to `timeout` for the rate limiter.
    pub fn sample(
        &self,
        batch_size: usize,
        timeout: Duration,
    ) -> Result<Vec<SampledItem>, ReplayError> {
        let batch = self.sample_encoded(batch_size, timeout)?;
        Ok(batch.into_iter().map(|(item, _)| item).collect())
    }

    /// [`Table::sample`], each item with its transition's wire encoding (shared, not copied).
    pub(crate) fn sample_encoded(
        &self,
        batch_size: usize,
        timeout: Duration,
    ) -> Result<Vec<(SampledItem, Bytes)>, ReplayError> {
        at_least("batch_size", batch_size, 1)?;
        let n = batch_size as u64;
        let state = self.lock();
        let mut state = self.wait_until(state, timeout, "sample", |s| can_sample(s, n))?;
        Ok(self.draw(&mut state, batch_size))
    }

    /// [`Table::sample_encoded`] when the rate limiter lets the batch be drawn now, `None`
    /// (nothing drawn, no wait or timeout counted) when it would have to wait.
    pub(crate) fn try_sample_encoded(
        &self,
        batch_size: usize,
    ) -> Result<Option<Vec<(SampledItem, Bytes)>>, ReplayError> {
        at_least("batch_size", batch_size, 1)?;
        let mut state = self.lock();
        Ok(can_sample(&state, batch_size as u64).then(|| self.draw(&mut state, batch_size)))
    }

    /// Draws a batch of `batch_size` from `state`, which the rate limiter lets be sampled.
    fn draw(&self, state: &mut State, batch_size: usize) -> Vec<(SampledItem, Bytes)> {
        let mut batch = Vec::with_capacity(batch_size);
        let mut exhausted = Vec::new();
        for k in 0..batch_size {
            let size = state.items.len();
            if size == 0 {
                break;
            }
            let total = state.tree.total();
            let (key, probability) = if total > 0.0 {
                // Stratified: draw k from the k-th of batch_size equal segments.
                let u: f64 = state.rng.random();
                let mass = (k as f64 + u) / batch_size as f64 * total;
                let slot = state.tree.find(mass).unwrap_or_default();
                let Some(key) = state.slot_keys[slot] else {
                    break;
                };
                (key, state.tree.get(slot) / total)
            } else {
                // Every priority is 0: uniform.
                let i = state.rng.random_range(0..size);
                let Some((&key, _)) = state.items.iter().nth(i) else {
                    break;
                };
                (key, 1.0 / size as f64)
            };
            let min_probability = state
                .tree
                .min()
                .filter(|_| total > 0.0)
                .map_or(probability, |m| m / total);
            let weight = if self.config.beta == 0.0 {
                1.0
            } else {
                (min_probability / probability).powf(self.config.beta)
            };
            let Some(item) = state.items.get_mut(&key) else {
                break;
            };
            item.info.times_sampled += 1;
            let sampled = SampledItem {
                info: item.info,
                transition: Arc::clone(&item.transition),
                probability,
                weight,
            };
            batch.push((sampled, item.encoded.clone()));
            let max = self.config.max_times_sampled;
            if max > 0 && item.info.times_sampled >= max {
                // Out of the draw for the rest of the batch, removed after it.
                state.tree.clear(item.slot);
                exhausted.push(key);
            }
        }
        for key in exhausted {
            self.remove_item(state, key);
        }
        state.samples += batch.len() as u64;
        state.limiter.counters.samples += batch.len() as u64;
        self.changed.notify_all();
        batch
    }

    /// Sets priorities by key. All priorities are checked first: one invalid value rejects
    /// the whole update and changes nothing.
    pub fn update_priorities(&self, updates: &[(u64, f64)]) -> Result<UpdateReport, ReplayError> {
        for (i, &(_, priority)) in updates.iter().enumerate() {
            non_negative("priority", priority).map_err(|e| e.within(format!("updates[{i}]")))?;
        }
        let mut state = self.lock();
        let mut report = UpdateReport::default();
        for &(key, priority) in updates {
            let Some(item) = state.items.get_mut(&key) else {
                report.unknown_keys.push(key);
                continue;
            };
            item.info.priority = priority;
            let slot = item.slot;
            let exhausted = self.config.max_times_sampled > 0
                && item.info.times_sampled >= self.config.max_times_sampled;
            if !exhausted {
                state.tree.set(slot, priority.powf(self.config.alpha));
            }
            state.max_priority = state.max_priority.max(priority);
            report.updated += 1;
        }
        Ok(report)
    }

    /// The table's current state.
    pub fn info(&self) -> TableInfo {
        let state = self.lock();
        TableInfo {
            config: self.config.clone(),
            size: state.items.len(),
            bytes: state.bytes,
            inserts: state.inserts,
            samples: state.samples,
            evictions: state.evictions,
            priority_total: state.tree.total(),
            max_priority: state.max_priority,
            limiter: state.limiter.counters,
            limiter_diff: state.limiter.diff(),
            limiter_settings: state.limiter.settings(),
            waits: state.waits,
        }
    }

    /// At most `limit` items in the given order.
    pub fn list(&self, order: ItemOrder, limit: usize) -> Vec<ItemInfo> {
        let state = self.lock();
        match order {
            ItemOrder::Insertion => state.items.values().take(limit).map(|i| i.info).collect(),
            ItemOrder::Priority => {
                let mut all: Vec<ItemInfo> = state.items.values().map(|i| i.info).collect();
                drop(state);
                let k = limit.min(all.len());
                if k < all.len() {
                    all.select_nth_unstable_by(k, |a, b| b.priority.total_cmp(&a.priority));
                    all.truncate(k);
                }
                all.sort_by(|a, b| b.priority.total_cmp(&a.priority).then(a.key.cmp(&b.key)));
                all
            }
        }
    }

    /// Counts of item priorities in `bins` equal bins over `[0, max priority]`:
    /// `(lower, upper, count)`.
    pub fn histogram(&self, bins: usize) -> Vec<(f64, f64, u64)> {
        let bins = bins.max(1);
        let priorities: Vec<f64> = self
            .lock()
            .items
            .values()
            .map(|i| i.info.priority)
            .collect();
        let max = priorities.iter().copied().fold(0.0, f64::max);
        let width = if max > 0.0 { max / bins as f64 } else { 1.0 };
        let mut counts = vec![0u64; bins];
        for p in priorities {
            counts[((p / width) as usize).min(bins - 1)] += 1;
        }
        counts
            .into_iter()
            .enumerate()
            .map(|(i, c)| (i as f64 * width, (i + 1) as f64 * width, c))
            .collect()
    }

    /// One item with its transition.
    pub fn get(&self, key: u64) -> Result<(ItemInfo, Arc<Transition>), ReplayError> {
        let state = self.lock();
        state
            .items
            .get(&key)
            .map(|item| (item.info, Arc::clone(&item.transition)))
            .ok_or_else(|| ReplayError::UnknownKey {
                table: self.config.name.clone(),
                key,
            })
    }

    /// Removes every item and zeroes the counters.
    pub fn reset(&self) {
        let mut state = self.lock();
        let closed = state.closed;
        *state = Self::empty_state(&self.config);
        state.closed = closed;
        drop(state);
        self.changed.notify_all();
    }

    /// A consistent copy of the counters and the items (shared, not copied): the lock is held
    /// only while the index is copied.
    pub fn snapshot(&self) -> TableSnapshot {
        let state = self.lock();
        TableSnapshot {
            next_key: state.next_key,
            inserts: state.inserts,
            samples: state.samples,
            evictions: state.evictions,
            limiter: state.limiter.counters,
            items: state
                .items
                .values()
                .map(|i| (i.info, Arc::clone(&i.transition)))
                .collect(),
        }
    }

    /// Replaces the contents with a snapshot: items, priorities, keys and counters come back
    /// exactly. Items beyond the capacity are dropped oldest first (and counted evicted).
    pub fn restore(&self, snapshot: TableSnapshot) {
        let skip = snapshot.items.len().saturating_sub(self.config.capacity);
        // Before the lock, one item at a time (each old buffer freed as its item is encoded).
        let items: Vec<_> = snapshot
            .items
            .into_iter()
            .skip(skip)
            .map(|(info, transition)| {
                let owned = Arc::try_unwrap(transition).unwrap_or_else(|shared| (*shared).clone());
                let (transition, encoded) = with_encoding(owned);
                (info, Arc::new(transition), encoded)
            })
            .collect();
        let mut state = self.lock();
        let closed = state.closed;
        *state = Self::empty_state(&self.config);
        state.closed = closed;
        for (info, transition, encoded) in items {
            let Some(slot) = state.free_slots.pop() else {
                break;
            };
            state.slot_keys[slot] = Some(info.key);
            let exhausted = self.config.max_times_sampled > 0
                && info.times_sampled >= self.config.max_times_sampled;
            if !exhausted {
                state.tree.set(slot, info.priority.powf(self.config.alpha));
            }
            state.max_priority = state.max_priority.max(info.priority);
            state.bytes += info.bytes;
            state.items.insert(
                info.key,
                Item {
                    info,
                    slot,
                    transition,
                    encoded,
                },
            );
        }
        state.next_key = snapshot.next_key;
        state.inserts = snapshot.inserts;
        state.samples = snapshot.samples;
        state.evictions = snapshot.evictions + skip as u64;
        state.limiter.counters = snapshot.limiter;
        state.limiter.counters.deletes += skip as u64;
        drop(state);
        self.changed.notify_all();
    }

    /// Wakes every blocked call, which then fails with [`ReplayError::Closed`]; later calls
    /// that would block fail at once. Used at shutdown.
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }
}
