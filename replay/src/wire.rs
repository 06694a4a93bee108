//! Conversions between the table's bookkeeping types and their wire forms.

use std::sync::Arc;

use fa_ddqn_proto::replay::v1 as pb;

use crate::error::InvalidField;
use crate::table::{ItemInfo, SampledItem, TableInfo};
use crate::transition::{Transition, TransitionShape};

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

impl SampledItem {
    /// Validates a sampled item received from a server against `shape`, naming the field
    /// under the path prefix `field`.
    pub fn from_proto(
        field: &str,
        item: pb::SampledItem,
        shape: &TransitionShape,
    ) -> Result<Self, InvalidField> {
        let info = item
            .info
            .ok_or_else(|| InvalidField::new(format!("{field}.info"), "is missing"))?;
        if !(item.probability > 0.0 && item.probability <= 1.0) {
            return Err(InvalidField::new(
                format!("{field}.probability"),
                format!("must be in (0, 1], got {}", item.probability),
            ));
        }
        if !(item.weight > 0.0 && item.weight.is_finite()) {
            return Err(InvalidField::new(
                format!("{field}.weight"),
                format!("must be positive and finite, got {}", item.weight),
            ));
        }
        let transition =
            Transition::from_proto(&format!("{field}.transition"), item.transition, shape)?;
        Ok(Self {
            info: info.into(),
            transition: Arc::new(transition),
            probability: item.probability,
            weight: item.weight,
        })
    }
}
