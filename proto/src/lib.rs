//! The wire contract of fa-ddqn: Rust code generated from the `.proto` files beside this
//! crate (the one source of the contract), plus the encoded descriptor set for gRPC
//! reflection.
//!
//! This crate holds generated types, and how they go on the wire: the codec of every
//! generated client and server ([`codec`]) and the framing that sends and reads a message
//! without copying its long `bytes` fields ([`shared`]). It must not depend on any other
//! fa-ddqn crate: domain crates convert to and from these types at their edges, with
//! validation.

#![allow(missing_docs, unused_qualifications, clippy::doc_markdown)]

pub mod codec;
pub mod shared;

/// The replay service and its messages (`fa_ddqn.replay.v1`).
pub mod replay {
    /// Version 1.
    pub mod v1 {
        tonic::include_proto!("fa_ddqn.replay.v1");
    }
}

/// The learner's weight service (`fa_ddqn.learner.v1`).
pub mod learner {
    /// Version 1.
    pub mod v1 {
        tonic::include_proto!("fa_ddqn.learner.v1");
    }
}

/// The policy service and its messages (`fa_ddqn.policy.v1`).
pub mod policy {
    /// Version 1.
    pub mod v1 {
        tonic::include_proto!("fa_ddqn.policy.v1");
    }
}

/// Encoded `FileDescriptorSet` of every `.proto` file, for `tonic-reflection`.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("fa_ddqn_descriptor");
