//! Conversions between the table's bookkeeping types and their wire forms.

use std::sync::Arc;

use fa_ddqn_proto::replay::v1 as pb;

use fa_ddqn_check::{InvalidField, at_most, positive};
use fa_ddqn_experience::{ItemInfo, SampledItem, Transition, TransitionShape};

use crate::table::TableInfo;
use crate::transition::TransitionWire;

/// The wire form of an item's bookkeeping.
pub(crate) fn item_info_to_proto(info: &ItemInfo) -> pb::ItemInfo {
    pb::ItemInfo {
        key: info.key,
        priority: info.priority,
        times_sampled: info.times_sampled,
        inserted_at_ms: info.inserted_at_ms,
        bytes: info.bytes,
    }
}

/// An item's bookkeeping from its wire form.
pub(crate) fn item_info_from_proto(info: pb::ItemInfo) -> ItemInfo {
    ItemInfo {
        key: info.key,
        priority: info.priority,
        times_sampled: info.times_sampled,
        inserted_at_ms: info.inserted_at_ms,
        bytes: info.bytes,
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

/// The conversion of a sampled item from its wire type.
pub trait SampledItemWire: Sized {
    /// Validates a sampled item received from a server against `shape`, naming the field
    /// under the path prefix `field`.
    fn from_proto(
        field: &str,
        item: pb::SampledItem,
        shape: &TransitionShape,
    ) -> Result<Self, InvalidField>;
}

impl SampledItemWire for SampledItem {
    fn from_proto(
        field: &str,
        item: pb::SampledItem,
        shape: &TransitionShape,
    ) -> Result<Self, InvalidField> {
        let info = item
            .info
            .ok_or_else(|| InvalidField::new(format!("{field}.info"), "is missing"))?;
        positive("probability", item.probability)
            .and_then(|()| at_most("probability", item.probability, 1.0))
            .and_then(|()| positive("weight", item.weight))
            .map_err(|e| e.within(field))?;
        let transition =
            Transition::from_proto(&format!("{field}.transition"), item.transition, shape)?;
        Ok(Self {
            info: item_info_from_proto(info),
            transition: Arc::new(transition),
            probability: item.probability,
            weight: item.weight,
        })
    }
}
