//! The neural networks of FA-DDQN, in one place for the actor (inference) and the learner
//! (training): the affordance Q-network Ψ_A ([`qnet`]), the Siamese target-similarity net
//! Ψ_T ([`siamese`]), their shared layers ([`layers`]), the conversion of stored replay
//! observations into network inputs ([`input`]) and checked safetensors files ([`weights`]).
//!
//! This crate owns tensors and libtorch. It must not depend on the simulator's physics, on
//! gRPC services or on an async runtime; it reads the experience types of
//! `fa-ddqn-experience` only.

pub mod error;
pub mod input;
pub mod layers;
pub mod qnet;
pub mod siamese;
pub mod weights;

pub use error::ModelError;
pub use input::{
    ActionMask, DescentFootprint, InputChannels, action_mask, mask_to_grid, state_tensor,
    valid_actions,
};
pub use layers::TrunkKind;
pub use qnet::{QNetConfig, QNetGeometry, QNetwork};
pub use siamese::{SiameseConfig, SiameseNet, TargetSimilarity};
