//! `train-siamese`: Ψ_T trained on simulator crops (Section V-A.2), its Fig. 3 similarity
//! matrix on held-out crops, and loading it for a run.

use std::fmt::Write as _;
use std::path::Path;

use fa_ddqn_actor::siamese_data::{self, CLASSES, CropSet};
use fa_ddqn_models::similarity_matrix;
use fa_ddqn_models::{SiameseNet, TargetSimilarity};
use fa_ddqn_perception::crop_side;
use fa_ddqn_sim::SceneGenerator;
use fa_ddqn_sim::export::write_png;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;

use crate::config::RunConfig;
use crate::error::{IoContext as _, Result, TrainingError};
use crate::images::grey_levels;

/// The file name of Siamese weights in a run directory.
pub const WEIGHTS_FILE: &str = "siamese.safetensors";

/// Held-out quality of a trained Siamese net.
#[derive(Debug, Clone, PartialEq)]
pub struct SiameseReport {
    /// Mean similarity (eq. 6) between held-out crops of class i and class j.
    pub class_means: Vec<Vec<f64>>,
    /// Final training loss.
    pub final_loss: f64,
    /// Crops trained on.
    pub train_crops: usize,
    /// Held-out crops.
    pub heldout_crops: usize,
}

impl SiameseReport {
    /// Mean of the diagonal (same class).
    pub fn same_class_mean(&self) -> f64 {
        let k = self.class_means.len();
        (0..k).map(|i| self.class_means[i][i]).sum::<f64>() / k as f64
    }

    /// Mean of the off-diagonal (different classes).
    pub fn cross_class_mean(&self) -> f64 {
        let k = self.class_means.len();
        let mut sum = 0.0;
        for i in 0..k {
            for j in 0..k {
                if i != j {
                    sum += self.class_means[i][j];
                }
            }
        }
        sum / (k * (k - 1)) as f64
    }

    /// The matrix as a markdown table.
    pub fn markdown(&self) -> String {
        let mut out = String::from("| similarity |");
        for name in CLASSES {
            let _ = write!(out, " {name} |");
        }
        out.push_str("\n|---|");
        out.push_str(&"---|".repeat(CLASSES.len()));
        for (name, row) in CLASSES.iter().zip(&self.class_means) {
            let _ = write!(out, "\n| {name} |");
            for v in row {
                let _ = write!(out, " {v:.3} |");
            }
        }
        out.push('\n');
        out
    }
}

const TRAINING_GENERATORS: [SceneGenerator; 3] = [
    SceneGenerator::Phase1,
    SceneGenerator::Phase2,
    SceneGenerator::Phase3,
];

/// Generates the dataset, trains Ψ_T, saves the weights (with the target's reference crop)
/// and the Fig. 3 matrix (`similarity.png`, `similarity.md`) into `out`.
pub fn train_siamese(config: &RunConfig, out: &Path) -> Result<(TargetSimilarity, SiameseReport)> {
    let section = &config.siamese;
    let sim = &config.sim;
    let perception = &config.perception;
    std::fs::create_dir_all(out).io("create", out)?;
    let train = siamese_data::generate(
        sim,
        perception,
        &TRAINING_GENERATORS,
        section.train_per_class,
        section.seed,
    )?;
    let heldout = siamese_data::generate(
        sim,
        perception,
        &TRAINING_GENERATORS,
        section.heldout_per_class,
        section.seed.wrapping_add(0x5EED),
    )?;
    tch::manual_seed(section.seed as i64);
    let side = crop_side(perception);
    let mut net = SiameseNet::new(&section.net, side, Device::Cpu)?;
    let data = net.crops_tensor(&train.crops)?;
    let mut rng = ChaCha8Rng::seed_from_u64(section.seed);
    let final_loss = net.train(&data, &train.labels, &mut rng)?;
    let reference =
        siamese_data::target_reference(sim, perception, SceneGenerator::Phase1, section.seed)?;
    let model = TargetSimilarity::new(net, &reference)?;
    let report = evaluate(&model, &heldout, final_loss, train.crops.len())?;
    model.save(&out.join(WEIGHTS_FILE))?;
    let markdown = out.join("similarity.md");
    std::fs::write(&markdown, report.markdown()).io("write", &markdown)?;
    write_matrix_png(&report.class_means, &out.join("similarity.png"))?;
    Ok((model, report))
}

fn evaluate(
    model: &TargetSimilarity,
    heldout: &CropSet,
    final_loss: f64,
    train_crops: usize,
) -> Result<SiameseReport> {
    let net = model.net();
    let crops = net.crops_tensor(&heldout.crops)?;
    let embeddings = tch::no_grad(|| net.embed(&crops))?;
    let s = Vec::<f32>::try_from(similarity_matrix(&embeddings, &embeddings).flatten(0, -1))?;
    Ok(SiameseReport {
        class_means: siamese_data::class_means(&s, &heldout.labels),
        final_loss,
        train_crops,
        heldout_crops: heldout.crops.len(),
    })
}

/// A grey-level picture of the matrix: one 64-pixel square per cell, white = 1.
fn write_matrix_png(matrix: &[Vec<f64>], path: &Path) -> Result<()> {
    const CELL: usize = 64;
    let side = matrix.len() * CELL;
    let values: Vec<f32> = (0..side * side)
        .map(|i| matrix[(i / side) / CELL][(i % side) / CELL] as f32)
        .collect();
    Ok(write_png(
        path,
        side,
        png::ColorType::Grayscale,
        &grey_levels(&values, 0.0, 1.0),
    )?)
}

/// The Siamese model of a run: `[siamese].weights` when set, else the run directory's
/// `siamese.safetensors`, trained there first when missing.
///
/// Processes of one run that start together (a learner and its actors) take turns through
/// an advisory lock on `siamese.safetensors.lock`: the first trains and writes the weights,
/// the others wait for it and then load the same file. The operating system drops the lock
/// of a process that dies, so a crashed trainer never blocks the others.
pub fn load_or_train(config: &RunConfig, run_dir: &Path) -> Result<TargetSimilarity> {
    let path = match &config.siamese.weights {
        Some(path) => path.clone(),
        None => {
            let path = run_dir.join(WEIGHTS_FILE);
            if !path.exists() {
                let _turn = lock_run_file(run_dir, &format!("{WEIGHTS_FILE}.lock"))?;
                // Another process may have trained them while this one waited.
                if !path.exists() {
                    tracing::info!(path = %path.display(), "no Siamese weights yet: training them (fa-ddqn train-siamese)");
                    let (model, report) = train_siamese(config, run_dir)?;
                    tracing::info!(
                        same_class = report.same_class_mean(),
                        cross_class = report.cross_class_mean(),
                        "Siamese net trained"
                    );
                    return Ok(model);
                }
            }
            path
        }
    };
    load_siamese(config, &path)
}

/// Waits for and takes an exclusive advisory lock on `run_dir/name` (created if missing);
/// the lock is released when the returned file is dropped.
fn lock_run_file(run_dir: &Path, name: &str) -> Result<std::fs::File> {
    std::fs::create_dir_all(run_dir).io("create", run_dir)?;
    let path = run_dir.join(name);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .io("open", &path)?;
    file.lock().io("lock", &path)?;
    Ok(file)
}

/// Loads Siamese weights from `path` into a net built from `config`'s `[siamese.net]`.
pub fn load_siamese(config: &RunConfig, path: &Path) -> Result<TargetSimilarity> {
    let side = crop_side(&config.perception);
    TargetSimilarity::load(path, &config.siamese.net, side, Device::Cpu).map_err(|source| {
        TrainingError::LoadSiamese {
            path: path.to_owned(),
            source,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_process_at_a_time_holds_the_run_files_lock() {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("run");
        let held = lock_run_file(&run_dir, "weights.lock").unwrap();
        // A second open file description of the same file, as another process would have.
        let other = std::fs::OpenOptions::new()
            .write(true)
            .open(run_dir.join("weights.lock"))
            .unwrap();
        assert!(
            matches!(other.try_lock(), Err(std::fs::TryLockError::WouldBlock)),
            "the lock must exclude a second holder"
        );
        drop(held);
        other
            .try_lock()
            .expect("free once the first holder is gone");
    }
}
