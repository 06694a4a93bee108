//! Conversions between the table's bookkeeping types and their wire forms.

use fa_ddqn_proto::replay::v1 as pb;

use crate::table::{ItemInfo, TableInfo};

impl From<&ItemInfo> for pb::ItemInfo {
    fn from(info: &ItemInfo) -> Self {
        Self {
            key: info.key,
            priority: info.priority,
            times_sampled: info.times_sampled,
            inserted_at_ms: info.inserted_at_ms,
            bytes: info.bytes,
        }
    }
}

impl From<pb::ItemInfo> for ItemInfo {
    fn from(info: pb::ItemInfo) -> Self {
        Self {
            key: info.key,
            priority: info.priority,
            times_sampled: info.times_sampled,
            inserted_at_ms: info.inserted_at_ms,
            bytes: info.bytes,
        }
    }
}

impl From<&TableInfo> for pb::TableInfo {
    fn from(t: &TableInfo) -> Self {
        let (samples_per_insert, min_size_to_sample, min_diff, max_diff) = t.limiter_settings;
        let w = &t.waits;
        Self {
            name: t.config.name.clone(),
            size: t.size as u64,
            capacity: t.config.capacity as u64,
            bytes: t.bytes,
            max_bytes: t.config.max_bytes,
            inserts: t.inserts,
            samples: t.samples,
            evictions: t.evictions,
            priority_total: t.priority_total,
            max_priority: t.max_priority,
            alpha: t.config.alpha,
            beta: t.config.beta,
            max_times_sampled: t.config.max_times_sampled,
            rate_limiter: Some(pb::RateLimiterInfo {
                samples_per_insert,
                min_size_to_sample,
                min_diff,
                max_diff,
                diff: t.limiter_diff,
                blocked_inserts: w.blocked_inserts,
                blocked_samples: w.blocked_samples,
                insert_wait_seconds: w.insert_wait.as_secs_f64(),
                sample_wait_seconds: w.sample_wait.as_secs_f64(),
                insert_timeouts: w.insert_timeouts,
                sample_timeouts: w.sample_timeouts,
            }),
        }
    }
}
