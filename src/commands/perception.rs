//! `fa-ddqn perception-report`: segmentation quality (mean IoU) against the simulator's
//! ground truth for every built-in generator.

use anyhow::Result;
use fa_ddqn_perception::segmentation_report;
use fa_ddqn_sim::SceneGenerator;

use crate::ConfigArgs;

/// Flags of `fa-ddqn perception-report`.
#[derive(Debug, clap::Args)]
pub struct PerceptionReportArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Scenes per generator.
    #[arg(long, default_value_t = 500)]
    scenes: usize,
    /// Seed of the first scene.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Only these generators (repeat); default: all.
    #[arg(long = "generator")]
    generators: Vec<SceneGenerator>,
}

/// Runs the command.
pub fn run(args: &PerceptionReportArgs) -> Result<()> {
    let config = args.config.load()?;
    let generators = if args.generators.is_empty() {
        SceneGenerator::ALL.to_vec()
    } else {
        args.generators.clone()
    };
    println!("| generator | scenes | objects | mean IoU | missed | spurious |");
    println!("|---|---|---|---|---|---|");
    for generator in generators {
        let r = segmentation_report(
            &config.sim,
            &config.perception,
            generator,
            args.scenes,
            args.seed,
        )?;
        println!(
            "| {} | {} | {} | {:.3} | {} | {} |",
            generator, r.scenes, r.objects, r.mean_iou, r.missed, r.spurious
        );
    }
    Ok(())
}
