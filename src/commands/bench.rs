//! `fa-ddqn bench`: training-iteration times of the Q-network trunks, side by side;
//! `fa-ddqn bench-cluster`: embedded vs. cluster throughput.

use anyhow::{Context, Result};
use fa_ddqn::bench::{iteration_times, perception_step_ms, policy_service_steps};
use fa_ddqn_models::{QNetConfig, TrunkKind};
use fa_ddqn_runtime::bench::cluster_throughput;
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::systems::System;

use crate::ConfigArgs;

/// Flags of `fa-ddqn bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Repetitions per configuration (the median is printed).
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Also time the paper's ResNet-34 trunks at full resolution (seconds per step on a CPU).
    #[arg(long)]
    resnet34: bool,
    /// Instead of the trunks: time the policy service's `Step` with this checkpoint (a
    /// run's `policy/` or a checkpoint directory), in process and over gRPC on loopback with
    /// heightmaps and with camera frames.
    #[arg(long, value_name = "CHECKPOINT")]
    policy_service: Option<std::path::PathBuf>,
    /// The system whose checkpoint `--policy-service` serves.
    #[arg(long, default_value = "fa-ddqn")]
    policy_system: System,
    /// Episodes of Table I's known set per path for `--policy-service`.
    #[arg(long, default_value_t = 20)]
    policy_episodes: usize,
}

/// Prints the `--policy-service` table.
fn policy_service(
    config: &RunConfig,
    args: &BenchArgs,
    checkpoint: &std::path::Path,
) -> Result<()> {
    let steps = policy_service_steps(config, args.policy_system, checkpoint, args.policy_episodes)
        .with_context(|| format!("timing the policy service with {}", checkpoint.display()))?;
    println!(
        "policy service `Step`, {} episodes of the known set (eval.seed {}) per path, {} libtorch threads",
        args.policy_episodes,
        config.eval.seed,
        tch::get_num_threads()
    );
    println!("| path | request (bytes) | steps | median (ms) | p90 (ms) | mean (ms) |");
    println!("|---|---|---|---|---|---|");
    for (name, bytes, ms) in [
        (
            "in process (no transport)",
            steps.heightmap_bytes,
            &steps.in_process_ms,
        ),
        (
            "gRPC, heightmap",
            steps.heightmap_bytes,
            &steps.heightmap_ms,
        ),
        (
            "gRPC, camera frame (reprojected by the service)",
            steps.frame_bytes,
            &steps.frame_ms,
        ),
    ] {
        let mut sorted = ms.clone();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        let mean = sorted.iter().sum::<f64>() / sorted.len() as f64;
        println!(
            "| {name} | {bytes} | {} | {:.1} | {:.1} | {mean:.1} |",
            sorted.len(),
            at(0.5),
            at(0.9)
        );
    }
    Ok(())
}

/// Runs the command.
pub fn run(args: &BenchArgs) -> Result<()> {
    let config = args.config.load()?;
    if let Some(checkpoint) = &args.policy_service {
        return policy_service(&config, args, checkpoint);
    }
    let device = config.train.device.device()?;
    let mut models = vec![
        QNetConfig {
            trunk: TrunkKind::Small,
            qmap_downsample: 4,
            input_downsample: 2,
            max_batch: 0,
        },
        QNetConfig {
            trunk: TrunkKind::SmallWide,
            qmap_downsample: 4,
            input_downsample: 2,
            max_batch: 0,
        },
        QNetConfig {
            trunk: TrunkKind::Small,
            qmap_downsample: 4,
            input_downsample: 1,
            max_batch: 0,
        },
    ];
    if args.resnet34 {
        models.push(QNetConfig {
            trunk: TrunkKind::Resnet34,
            qmap_downsample: 1,
            input_downsample: 1,
            max_batch: 38,
        });
    }
    println!(
        "device {device:?}, {} threads, {} rotations, batch {}, median of {} reps",
        tch::get_num_threads(),
        config.sim.rotations.count(),
        config.learner.batch_size,
        args.reps
    );
    // The PyTorch reference (scripts/bench-vs-pytorch.sh) reads this line to run with the
    // same allocator settings as this process.
    match crate::allocator::as_glibc_tunables() {
        Some(tunables) => println!("allocator: GLIBC_TUNABLES={tunables}"),
        None => println!("allocator: the platform's default"),
    }
    println!(
        "perception step (segment + match + Λ_F + Siamese S + paint) at {0}×{0}, one thread: {1:.2} ms",
        config.sim.workspace.resolution_px,
        perception_step_ms(&config, args.reps.max(5) * 4)?
    );
    println!("| trunk | input | Q-map | select (ms) | learn (ms) | iteration (ms) |");
    println!("|---|---|---|---|---|---|");
    let side = config.sim.workspace.resolution_px;
    for t in iteration_times(&config, &models, args.reps, device)? {
        let input = side / t.input_downsample;
        let q = side / t.qmap_downsample;
        println!(
            "| {} | {input}² | {q}² | {:.0} | {:.0} | {:.0} |",
            t.trunk.name(),
            t.select_ms,
            t.learn_ms,
            t.select_ms + t.learn_ms
        );
    }
    Ok(())
}

/// Flags of `fa-ddqn bench-cluster`.
#[derive(Debug, clap::Args)]
pub struct BenchClusterArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Transitions per run.
    #[arg(long, default_value_t = 120)]
    iterations: u64,
    /// Cluster sizes to measure after the embedded mode.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    actors: Vec<u32>,
    /// Where the runs go (default: a temporary directory, removed afterwards).
    #[arg(long)]
    work_dir: Option<std::path::PathBuf>,
    /// Cluster actors run ahead of the learner (`distributed.lockstep = false`) whatever the
    /// config says: the per-role costs behind the "actors one learner feeds" column.
    #[arg(long)]
    free_running: bool,
}

/// Runs `fa-ddqn bench-cluster`.
pub fn run_cluster(args: &BenchClusterArgs) -> Result<()> {
    let config = args.config.load_with(|config| {
        config.apply_system(config.train.system);
        if args.free_running {
            config.distributed.lockstep = false;
        }
    })?;
    let temporary;
    let work = match &args.work_dir {
        Some(dir) => dir.clone(),
        None => {
            temporary = tempfile::tempdir().context("cannot create a temporary directory")?;
            temporary.path().to_path_buf()
        }
    };
    let executable = std::env::current_exe().context("cannot find the fa-ddqn executable")?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    println!(
        "config {}, {cores} cores; libtorch threads: embedded {}, each cluster role {}",
        args.config
            .config
            .as_deref()
            .map_or("(defaults)".into(), |p| p.display().to_string()),
        match config.train.threads {
            0 => tch::get_num_threads().max(1) as usize,
            n => n,
        },
        match config.train.threads {
            0 => "the cores shared out among learner and actors".to_owned(),
            n => n.to_string(),
        }
    );
    let report = cluster_throughput(&config, args.iterations, &args.actors, executable, &work)?;
    print!("{report}");
    Ok(())
}
