//! One module per subcommand.

pub mod bench;
pub mod ceiling;
pub mod config;
pub mod curves;
pub mod eval;
pub mod health;
pub mod info;
pub mod perception;
pub mod qmap;
pub mod render;
pub mod replay;
pub mod roles;
pub mod select;
pub mod serve_policy;
pub mod siamese;
pub mod tls;
pub mod train;
