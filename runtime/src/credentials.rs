//! What a role proves and checks on its gRPC connections: the bearer tokens of `[auth]` and
//! the TLS material of `[tls]`, read once when the role starts.

use anyhow::{Context, Result};
use fa_ddqn_replay::{Tls, Tokens};
use fa_ddqn_training::config::RunConfig;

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
            tokens: Tokens::from_config(&config.auth).context("invalid [auth] tokens")?,
            tls: Tls::from_config(&config.tls).context("invalid [tls] settings")?,
        })
    }
}
