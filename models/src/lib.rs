//! The neural networks of FA-DDQN, in one place for the actor (inference) and the learner
//! (training): the affordance Q-network Ψ_A ([`QNetwork`]), the Siamese target-similarity
//! net Ψ_T ([`SiameseNet`], [`TargetSimilarity`]), their shared trunks ([`TrunkKind`]), the
//! conversion of stored replay observations into network inputs ([`stored_planes`],
//! [`input_batch`], [`state_tensor`], [`valid_actions`]) and checked safetensors files ([`weights`]).
//!
//! This crate owns tensors and libtorch. It must not depend on the simulator's physics, on
//! gRPC services or on an async runtime; of the workspace it reads the experience types of
//! `fa-ddqn-experience` and checks its configs with `fa-ddqn-check`, nothing else.

mod error;
mod input;
mod layers;
mod qnet;
mod siamese;
pub mod weights;

pub use error::ModelError;
pub use input::{
    ActionMask, ActionValidity, DEPTH_SCALE_M, DescentFootprint, InputChannels, StoredPlanes,
    action_mask, input_batch, mask_tensor, mask_to_grid, masks_to_grid, state_tensor,
    stored_planes, valid_actions, valid_cells,
};
pub use layers::TrunkKind;
pub use qnet::{
    INPUT_CHANNELS, QNetConfig, QNetGeometry, QNetwork, argmax_valid, rotate, zero_states,
};
pub use siamese::{
    CROP_CHANNELS, CROP_STATISTICS, REFERENCE_KEY, SiameseConfig, SiameseNet, TargetSimilarity,
    similarity_matrix,
};
