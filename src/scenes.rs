//! Scene arguments of the command line: a built-in generator's name or a scene file.

use std::path::Path;

use anyhow::{Context, Result, bail};
use fa_ddqn_sim::{Env, SceneGenerator, SceneSpec, SimConfig};

/// The environment for `scene` — a generator name (phase1, …, novel-target) or the path of
/// a scene file (TOML) — with `seed` for its placements.
pub fn env_for(sim: &SimConfig, scene: &str, seed: u64) -> Result<Env> {
    match scene.parse::<SceneGenerator>() {
        Ok(generator) => Env::generate(sim, generator, seed)
            .with_context(|| format!("cannot generate a `{generator}` scene")),
        Err(not_a_generator) => {
            let path = Path::new(scene);
            if !path.exists() {
                bail!(
                    "{not_a_generator}, and no scene file `{}` exists",
                    path.display()
                );
            }
            let spec = SceneSpec::from_file(path)?;
            Env::new(sim, &spec, seed)
                .with_context(|| format!("cannot set up scene file `{}`", path.display()))
        }
    }
}
