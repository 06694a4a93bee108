//! What a role proves and checks on its gRPC connections: the bearer tokens of `[auth]` and
//! the TLS material of `[tls]`, read once when the role starts.

use fa_ddqn_replay::{Tls, Tokens};
use fa_ddqn_training::config::RunConfig;

use crate::error::{Result, RuntimeError};

/// The tokens and TLS settings of one role.
#[derive(Debug, Clone, Default)]
pub struct Credentials {
    /// The tokens it sends (and, as a server, accepts).
    pub tokens: Tokens,
    /// TLS (none: plaintext).
    pub tls: Option<Tls>,
}

impl Credentials {
    /// Reads `config`'s `[auth]` tokens and `[tls]` files.
    pub fn of(config: &RunConfig) -> Result<Self> {
        Ok(Self {
            tokens: Tokens::from_config(&config.auth).map_err(RuntimeError::Auth)?,
            tls: Tls::from_config(&config.tls).map_err(RuntimeError::Tls)?,
        })
    }
}
