//! Reverb's rate limiter: a minimum size before sampling, and samples-per-insert kept within
//! an error band.
//!
//! With `diff = inserts · samples_per_insert − samples`, an insert is allowed while the table
//! holds fewer than `min_size_to_sample` items or while `diff` after it stays at or below
//! `max_diff`; a sample of `n` items is allowed when the table holds at least
//! `min_size_to_sample` items and `diff` after it stays at or above `min_diff`. Blocking,
//! timeouts and the time spent waiting live in the table that owns the limiter.

use serde::{Deserialize, Serialize};

use fa_ddqn_check::{InvalidField, at_least, positive};

use crate::error::ConfigError;

/// Rate-limiter settings (the `[replay.tables.rate_limiter]` table of a config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimiterConfig {
    /// Items the table must hold before anything can be sampled.
    pub min_size_to_sample: u64,
    /// Target sampled items per inserted item; unset means no ratio is enforced (Reverb's
    /// `MinSize` limiter).
    pub samples_per_insert: Option<f64>,
    /// Allowed deviation of `diff` from `min_size_to_sample · samples_per_insert`
    /// (Reverb's `SampleToInsertRatio` error buffer).
    pub error_buffer: f64,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        Self {
            min_size_to_sample: 1,
            samples_per_insert: None,
            error_buffer: 0.0,
        }
    }
}

impl RateLimiterConfig {
    /// Checks the values, naming `table` and the offending field.
    pub fn validate(&self, table: &str) -> Result<(), ConfigError> {
        self.check()
            .map_err(|invalid| ConfigError::in_table(table, invalid))
    }

    /// The checks of [`validate`](Self::validate), fields named inside the table's entry.
    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        if let Some(spi) = self.samples_per_insert {
            positive("rate_limiter.samples_per_insert", spi)?;
            at_least("rate_limiter.error_buffer", self.error_buffer, spi.max(1.0)).map_err(
                |e| e.because("max(1, samples_per_insert), so that the limiter can make progress"),
            )?;
        }
        Ok(())
    }

    /// `(samples_per_insert, min_diff, max_diff)` as the limiter applies them.
    pub fn bounds(&self) -> (f64, f64, f64) {
        match self.samples_per_insert {
            Some(spi) => {
                let centre = self.min_size_to_sample as f64 * spi;
                (spi, centre - self.error_buffer, centre + self.error_buffer)
            }
            None => (1.0, f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// The limiter's counters. `deletes` counts items that left the table (evicted, removed
/// after `max_times_sampled`), so that `inserts − deletes` is the table's size.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LimiterCounters {
    /// Items inserted.
    pub inserts: u64,
    /// Items sampled.
    pub samples: u64,
    /// Items removed.
    pub deletes: u64,
}

/// The limiter: settings and counters.
#[derive(Debug, Clone, PartialEq)]
pub struct RateLimiter {
    samples_per_insert: f64,
    min_size_to_sample: u64,
    min_diff: f64,
    max_diff: f64,
    /// The counters, restored exactly from checkpoints.
    pub counters: LimiterCounters,
}

impl RateLimiter {
    /// A limiter with zeroed counters.
    pub fn new(config: &RateLimiterConfig) -> Self {
        let (samples_per_insert, min_diff, max_diff) = config.bounds();
        Self {
            samples_per_insert,
            min_size_to_sample: config.min_size_to_sample,
            min_diff,
            max_diff,
            counters: LimiterCounters::default(),
        }
    }

    fn size(&self) -> u64 {
        self.counters.inserts.saturating_sub(self.counters.deletes)
    }

    /// `inserts · samples_per_insert − samples`.
    pub fn diff(&self) -> f64 {
        self.counters.inserts as f64 * self.samples_per_insert - self.counters.samples as f64
    }

    /// `(samples_per_insert, min_size_to_sample, min_diff, max_diff)`.
    pub fn settings(&self) -> (f64, u64, f64, f64) {
        (
            self.samples_per_insert,
            self.min_size_to_sample,
            self.min_diff,
            self.max_diff,
        )
    }

    /// Whether one more insert is allowed now.
    pub fn can_insert(&self) -> bool {
        if self.size() < self.min_size_to_sample {
            return true;
        }
        (self.counters.inserts + 1) as f64 * self.samples_per_insert - self.counters.samples as f64
            <= self.max_diff
    }

    /// Whether a sample of `n` items is allowed now.
    pub fn can_sample(&self, n: u64) -> bool {
        self.size() >= self.min_size_to_sample.max(1) && self.diff() - n as f64 >= self.min_diff
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_size_limiter_only_waits_for_the_first_items() {
        let mut l = RateLimiter::new(&RateLimiterConfig {
            min_size_to_sample: 3,
            ..Default::default()
        });
        assert!(!l.can_sample(1));
        l.counters.inserts = 3;
        assert!(l.can_sample(1000));
        assert!(l.can_insert());
    }

    #[test]
    fn ratio_limiter_keeps_samples_per_insert_within_the_buffer() {
        let config = RateLimiterConfig {
            min_size_to_sample: 2,
            samples_per_insert: Some(4.0),
            error_buffer: 8.0,
        };
        config.validate("t").unwrap();
        let mut l = RateLimiter::new(&config);
        // min_diff = 2·4 − 8 = 0, max_diff = 16.
        assert_eq!(l.settings(), (4.0, 2, 0.0, 16.0));
        l.counters.inserts = 2;
        assert!(l.can_sample(8));
        assert!(!l.can_sample(9), "sampling past the ratio blocks");
        assert!(l.can_insert());
        l.counters.inserts = 4; // diff = 16
        assert!(
            !l.can_insert(),
            "inserting too far ahead of sampling blocks"
        );
        l.counters.samples = 4; // diff = 12
        assert!(l.can_insert());
    }

    #[test]
    fn an_error_buffer_too_small_to_progress_is_refused() {
        let config = RateLimiterConfig {
            min_size_to_sample: 1,
            samples_per_insert: Some(4.0),
            error_buffer: 1.0,
        };
        let err = config.validate("transitions").unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid replay config for table `transitions`: `rate_limiter.error_buffer`: must be \
             at least 4, got 1 (max(1, samples_per_insert), so that the limiter can make progress)"
        );
        assert_eq!(err.table.as_deref(), Some("transitions"));
        let config = RateLimiterConfig {
            samples_per_insert: Some(f64::NAN),
            ..config
        };
        let err = config.validate("t").unwrap_err();
        assert_eq!(err.invalid.field, "rate_limiter.samples_per_insert");
    }
}
