//! `fa-ddqn render`: writes a scene's colour, height and instance images as PNG, before and
//! after optional actions, with the resolved config and scene, so a person can look at it.

use std::path::PathBuf;
use std::str::FromStr;

use anyhow::{Context, Result};
use fa_ddqn_perception::{ReprojectOptions, reproject};
use fa_ddqn_sim::export::{height_image, write_frame_pngs, write_observation_pngs, write_png};
use fa_ddqn_sim::{Action, Env, StepOutcome};

use crate::ConfigArgs;
use fa_ddqn::scenes::env_for;
use fa_ddqn_training::config::RunConfig;

/// Flags of `fa-ddqn render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// A scene generator (phase1, phase2, phase3, known, novel-fixture, novel-target) or the
    /// path of a scene file (TOML).
    #[arg(long, default_value = "phase1")]
    scene: String,
    /// Seed of the scene and of its random placements.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// An action `x,y,phi`: pixel column and row as in the images, rotation in degrees.
    /// Repeat to execute several in order.
    #[arg(long = "action", value_name = "X,Y,PHI")]
    actions: Vec<PixelAction>,
    /// Also write each state through the perspective camera of `[sim.camera]`
    /// (`camera-color.png`, 16-bit `camera-depth.png` in millimetres) and that frame
    /// reprojected into the heightmap (`reprojected-color.png`, `reprojected-height.png`).
    #[arg(long)]
    camera: bool,
}

/// An action given in heightmap pixels and degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelAction {
    col: usize,
    row: usize,
    phi_deg: f32,
}

impl FromStr for PixelAction {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [x, y, phi] = parts[..] else {
            return Err(format!(
                "expected `x,y,phi` (pixel column, pixel row, degrees), got `{s}`"
            ));
        };
        let col = x
            .parse()
            .map_err(|_| format!("pixel column `{x}` is not a non-negative integer"))?;
        let row = y
            .parse()
            .map_err(|_| format!("pixel row `{y}` is not a non-negative integer"))?;
        let phi_deg: f32 = phi
            .parse()
            .map_err(|_| format!("rotation `{phi}` is not a number"))?;
        if !phi_deg.is_finite() {
            return Err(format!("rotation `{phi}` is not finite"));
        }
        Ok(Self { col, row, phi_deg })
    }
}

/// Runs the command.
pub fn run(args: &RenderArgs) -> Result<()> {
    let config = args.config.load()?;
    let sim = &config.sim;
    let mut env = env_for(sim, &args.scene, args.seed)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory `{}`", args.out.display()))?;
    config.write_resolved(&args.out.join("config.toml"))?;
    let scene_path = args.out.join("scene.toml");
    std::fs::write(&scene_path, env.scene().to_toml())
        .with_context(|| format!("cannot write `{}`", scene_path.display()))?;
    write_pngs(&env, args, &config, "00-before-")?;
    print_objects(&env);

    let mut outcomes: Vec<StepOutcome> = Vec::new();
    for (i, pixel) in args.actions.iter().enumerate() {
        let action = Action::from_pixel(&sim.workspace, pixel.row, pixel.col, pixel.phi_deg)?;
        let outcome = env
            .step(action)
            .with_context(|| format!("action {} ({pixel:?})", i + 1))?;
        write_pngs(&env, args, &config, &format!("{:02}-after-", i + 1))?;
        print_outcome(&env, &outcome);
        let done = outcome.end.is_some();
        outcomes.push(outcome);
        if done {
            if i + 1 < args.actions.len() {
                println!(
                    "episode ended; the remaining {} action(s) were not run",
                    args.actions.len() - i - 1
                );
            }
            break;
        }
    }
    if !outcomes.is_empty() {
        let path = args.out.join("steps.json");
        let json = serde_json::to_string_pretty(&outcomes).context("cannot serialise outcomes")?;
        std::fs::write(&path, json)
            .with_context(|| format!("cannot write `{}`", path.display()))?;
    }
    println!("wrote images to {}", args.out.display());
    Ok(())
}

/// The orthographic images and, with `--camera`, the camera frame and its reprojection.
fn write_pngs(env: &Env, args: &RenderArgs, config: &RunConfig, prefix: &str) -> Result<()> {
    write_observation_pngs(&env.observe(), &args.out, prefix)?;
    if args.camera {
        let frame = env.observe_camera();
        write_frame_pngs(&frame, &args.out, prefix)?;
        let options = ReprojectOptions {
            table_color: config.sim.render.table_color,
            ..ReprojectOptions::default()
        };
        let reprojected = reproject(&frame, &config.sim.workspace, &options)
            .context("cannot reproject the camera frame")?;
        let n = reprojected.heightmap.resolution;
        let dir = &args.out;
        write_png(
            &dir.join(format!("{prefix}reprojected-color.png")),
            n,
            png::ColorType::Rgb,
            &reprojected.heightmap.rgb,
        )?;
        let height = height_image(&reprojected.heightmap.height);
        write_png(
            &dir.join(format!("{prefix}reprojected-height.png")),
            n,
            png::ColorType::Grayscale,
            &height,
        )?;
    }
    Ok(())
}

fn print_objects(env: &Env) {
    let ws = &env.config().workspace;
    println!(
        "{:<4} {:<12} {:<8} {:<9} {:>6} {:>6}",
        "id", "name", "role", "anchored", "col", "row"
    );
    for o in env.objects() {
        let (row, col) = ws
            .world_to_pixel(o.position[0], o.position[1])
            .unwrap_or((usize::MAX, usize::MAX));
        println!(
            "{:<4} {:<12} {:<8} {:<9} {:>6} {:>6}",
            o.id.0,
            o.name,
            format!("{:?}", o.role).to_lowercase(),
            o.anchored,
            col,
            row
        );
    }
}

fn print_outcome(env: &Env, outcome: &StepOutcome) {
    let name = |id: Option<fa_ddqn_sim::ObjectId>| {
        id.map_or_else(
            || "-".to_owned(),
            |id| env.scene().objects[id.index()].name.clone(),
        )
    };
    if let Some(refusal) = &outcome.refused {
        let blocking: Vec<String> = refusal.blocking.iter().map(|&id| name(Some(id))).collect();
        println!(
            "step {}: refused, the finger would descend into {}",
            outcome.step,
            blocking.join(", ")
        );
        return;
    }
    println!(
        "step {}: acted on {}, lifted {}, grasp success {}, scoop depth {:.3} m{}",
        outcome.step,
        name(outcome.acted_on),
        name(outcome.lifted),
        outcome.grasp_success,
        outcome.scoop_depth_m,
        outcome
            .end
            .map_or_else(String::new, |end| format!(", episode ended: {end}")),
    );
}
