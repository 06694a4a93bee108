//! `fa-ddqn config`: checks a config file and prints it resolved (every key, defaults filled
//! in), as the run directory's `config.toml` would hold it.

use anyhow::{Context, Result};

use crate::ConfigArgs;

/// Runs the command.
pub fn run(args: &ConfigArgs) -> Result<()> {
    let config = args.load()?;
    print!(
        "{}",
        toml::to_string(&config).context("cannot serialise the config")?
    );
    Ok(())
}
