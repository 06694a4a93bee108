//! One module per subcommand.

pub mod eval;
pub mod info;
pub mod perception;
pub mod render;
pub mod replay;
pub mod siamese;
pub mod train;
