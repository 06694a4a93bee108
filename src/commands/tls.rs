//! `fa-ddqn tls generate`, the `--tls-dir` flag that every gRPC server and client command
//! takes, and the token-file flags of the servers.

use std::path::PathBuf;

use anyhow::{Context, Result};
use fa_ddqn_replay::{AuthConfig, DEFAULT_NAMES, Tls, TlsConfig, generate};

/// `--tls-dir`: the directory `fa-ddqn tls generate` wrote (`ca.pem`, `cert.pem`,
/// `key.pem`); it sets `tls.ca_file`, `tls.cert_file` and `tls.key_file`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TlsArgs {
    /// Speak TLS with the certificates in this directory (from `fa-ddqn tls generate`;
    /// overrides the `[tls]` files).
    #[arg(long, env = "FA_DDQN_TLS_DIR")]
    pub tls_dir: Option<PathBuf>,
}

impl TlsArgs {
    /// Applies the flag to a run config's `[tls]` section.
    pub fn apply(&self, tls: &mut TlsConfig) {
        if let Some(dir) = &self.tls_dir {
            tls.use_dir(dir);
        }
    }

    /// The TLS of a command-line client without a config (`replay inspect`, `health`): the
    /// directory's CA, and its certificate when it has one (for servers that require
    /// client certificates).
    pub fn client(&self) -> Result<Option<Tls>> {
        let Some(dir) = &self.tls_dir else {
            return Ok(None);
        };
        let mut config = TlsConfig::in_dir(dir);
        if !config.cert_file.as_ref().is_some_and(|f| f.exists()) {
            config.cert_file = None;
            config.key_file = None;
        }
        Tls::from_config(&config).with_context(|| format!("invalid --tls-dir `{}`", dir.display()))
    }
}

/// `--token-file`, `--read-token-file`: the bearer tokens a server's callers must carry.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TokenArgs {
    /// File holding the read-write token calls must carry (overrides `auth.token_file`;
    /// `FA_DDQN_TOKEN` wins over both).
    #[arg(long, env = "FA_DDQN_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// File holding the optional read-only token for the inspection calls (overrides
    /// `auth.read_token_file`; `FA_DDQN_READ_TOKEN` wins over both).
    #[arg(long, env = "FA_DDQN_READ_TOKEN_FILE")]
    pub read_token_file: Option<PathBuf>,
}

impl TokenArgs {
    /// Applies the flags to a run config's `[auth]` section.
    pub fn apply(&self, auth: &mut AuthConfig) {
        if let Some(file) = &self.token_file {
            auth.token_file = Some(file.clone());
        }
        if let Some(file) = &self.read_token_file {
            auth.read_token_file = Some(file.clone());
        }
    }
}

/// `fa-ddqn tls …`.
#[derive(Debug, clap::Subcommand)]
pub enum TlsCommand {
    /// Write a new CA and one certificate for every role (server and client use).
    Generate(GenerateArgs),
}

/// Flags of `fa-ddqn tls generate`.
#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    /// The directory to write `ca.pem`, `cert.pem` and `key.pem` into (created; existing
    /// files are not overwritten).
    #[arg(long)]
    out: PathBuf,
    /// A host name or IP address the certificate is also valid for (repeat the flag);
    /// localhost, 127.0.0.1, ::1, replay and learner are always in.
    #[arg(long = "name")]
    names: Vec<String>,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 365)]
    days: u32,
}

/// Runs `fa-ddqn tls …`.
pub fn run(command: &TlsCommand) -> Result<()> {
    match command {
        TlsCommand::Generate(args) => {
            let made = generate(&args.out, &args.names, args.days).with_context(|| {
                format!("cannot write certificates into `{}`", args.out.display())
            })?;
            println!("CA          {}", made.ca.display());
            println!("certificate {}", made.cert.display());
            println!("key         {} (owner only)", made.key.display());
            println!(
                "valid for   {} days, names {}",
                args.days,
                made.names.join(", ")
            );
            if made.names.len() == DEFAULT_NAMES.len() {
                println!("(add --name HOST for a server reached under another name)");
            }
            println!(
                "use it with --tls-dir {} (or FA_DDQN_TLS_DIR)",
                args.out.display()
            );
            Ok(())
        }
    }
}
