//! Learning curves of a run: `learning-curves.png` beside `metrics.csv`, drawn with
//! `plotters` (fonts from the `dejavu` crate, so nothing is read from the system).
//!
//! Six panels over the iterations, in windows of `window` iterations:
//! grasp success per curriculum phase (episodes ending in the window), the learning loss,
//! the acting network's Q-value of its greedy choices against the discounted return those
//! steps then earned (no bootstrap at a step limit), the reward by cause, the ground-truth
//! role of the object acted on, and ε with the share of refused actions.
//!
//! The same series go to TensorBoard event files (`tensorboard/` of the run, written with
//! `syntaxdot-summary`), tagged `panel/series` (`success/phase1`, `value/q_greedy`,
//! `acted_on/fixture`, …) at the iteration that ends each window: one computation
//! (`panels`) feeds both.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::error::{IoContext as _, Result, TrainingError};

/// One row of `metrics.csv`, the columns the curves need.
#[derive(Debug, Clone, Default)]
struct Row {
    iteration: u64,
    scenes: String,
    epsilon: f64,
    episode: u64,
    reward: f64,
    end: bool,
    success: bool,
    cause: String,
    acted_on: String,
    q_chosen: Option<f64>,
    loss: Option<f64>,
}

/// Per-window aggregates.
#[derive(Debug, Clone, Default)]
struct Window {
    steps: usize,
    episodes: BTreeMap<String, (usize, usize)>,
    loss: (f64, usize),
    q: (f64, usize),
    ret: (f64, usize),
    causes: BTreeMap<String, usize>,
    acted: BTreeMap<String, usize>,
    epsilon: f64,
}

/// The font family every figure of the project is drawn in (the embedded DejaVu Sans).
pub const FONT: &str = "sans-serif";

/// Registers [`FONT`] with plotters (once per process; nothing is read from the system).
pub fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| TrainingError::Internal {
                what: "load the embedded DejaVu font",
                reason: "ab_glyph cannot parse it".into(),
            });
    });
    result
}

fn read_rows(csv: &Path) -> Result<Vec<Row>> {
    let text = std::fs::read_to_string(csv).io("read", csv)?;
    let corrupt = |reason: String| TrainingError::Corrupt {
        path: csv.to_owned(),
        what: "a run's metrics".into(),
        reason,
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| corrupt("it is empty".into()))?
        .split(',')
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let need = |name: &str| col(name).ok_or_else(|| corrupt(format!("no `{name}` column")));
    let (it, sc, eps, ep, rw, end, succ) = (
        need("iteration")?,
        need("scenes")?,
        need("epsilon")?,
        need("episode")?,
        need("reward")?,
        need("end")?,
        need("grasp_success")?,
    );
    let (cause, acted, q, loss) = (
        col("reward_cause"),
        col("acted_on"),
        col("q_chosen"),
        col("loss"),
    );
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let get = |i: usize| f.get(i).copied().unwrap_or("");
        let num = |i: Option<usize>| i.and_then(|i| get(i).parse::<f64>().ok());
        rows.push(Row {
            iteration: get(it)
                .parse()
                .map_err(|_| corrupt(format!("row {}: bad iteration", n + 2)))?,
            scenes: get(sc).to_string(),
            epsilon: num(Some(eps)).unwrap_or(0.0),
            episode: get(ep).parse().unwrap_or(0),
            reward: num(Some(rw)).unwrap_or(0.0),
            end: !get(end).is_empty(),
            success: get(succ) == "true",
            cause: cause.map(|i| get(i).to_string()).unwrap_or_default(),
            acted_on: acted.map(|i| get(i).to_string()).unwrap_or_default(),
            q_chosen: num(q),
            loss: num(loss),
        });
    }
    Ok(rows)
}

/// The discounted return from each row to its episode's end (rows of one episode are
/// consecutive; an episode cut by the end of the file counts what it earned so far).
fn returns(rows: &[Row], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rows.len()];
    let mut next = 0.0;
    for i in (0..rows.len()).rev() {
        let continues =
            i + 1 < rows.len() && rows[i + 1].episode == rows[i].episode && !rows[i].end;
        let g = rows[i].reward + if continues { gamma * next } else { 0.0 };
        out[i] = g;
        next = g;
    }
    out
}

fn windows(rows: &[Row], gamma: f64, window: u64) -> BTreeMap<u64, Window> {
    let g = returns(rows, gamma);
    let mut out: BTreeMap<u64, Window> = BTreeMap::new();
    for (r, &ret) in rows.iter().zip(&g) {
        let w = out.entry(r.iteration / window).or_default();
        w.steps += 1;
        w.epsilon = r.epsilon;
        if r.end {
            let e = w.episodes.entry(r.scenes.clone()).or_default();
            e.0 += 1;
            e.1 += usize::from(r.success);
        }
        if let Some(l) = r.loss {
            w.loss.0 += l;
            w.loss.1 += 1;
        }
        if let Some(q) = r.q_chosen {
            w.q.0 += q;
            w.q.1 += 1;
            w.ret.0 += ret;
            w.ret.1 += 1;
        }
        *w.causes.entry(r.cause.clone()).or_default() += 1;
        *w.acted.entry(r.acted_on.clone()).or_default() += 1;
    }
    out
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Draws one panel of the picture `out`.
fn panel(
    out: &Path,
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    x_max: f64,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    let y_max = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|&(_, y)| y))
        .fold(0.0f64, f64::max);
    let y_min = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|&(_, y)| y))
        .fold(0.0f64, f64::min);
    let top = if y_max > y_min {
        y_max * 1.05
    } else {
        y_min + 1.0
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..x_max.max(1.0), y_min..top)
        .map_err(drawing(out))?;
    chart
        .configure_mesh()
        .x_desc("iteration")
        .y_desc(y_label)
        .label_style((FONT, 12))
        .draw()
        .map_err(drawing(out))?;
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(drawing(out))?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 12))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(drawing(out))?;
    Ok(())
}

/// The plotting library's errors while drawing `path`.
fn drawing<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> TrainingError + '_ {
    move |e| TrainingError::Draw {
        path: path.to_owned(),
        reason: e.to_string(),
    }
}

/// One line of a panel: its legend, its TensorBoard tag (below the panel's) and its
/// points as (window index, value).
#[derive(Debug, Clone)]
struct Series {
    label: String,
    tag: String,
    points: Vec<(u64, f64)>,
}

/// One panel of the PNG, one group of TensorBoard scalars.
#[derive(Debug, Clone)]
struct Panel {
    title: String,
    tag: &'static str,
    y_label: &'static str,
    series: Vec<Series>,
}

fn series(label: impl Into<String>, tag: impl Into<String>, points: Vec<(u64, f64)>) -> Series {
    Series {
        label: label.into(),
        tag: tag.into(),
        points,
    }
}

/// The curves of `rows` in windows of `window` iterations: the one computation behind the
/// PNG and the TensorBoard scalars.
fn panels(rows: &[Row], gamma: f64, window: u64) -> Vec<Panel> {
    let agg = windows(rows, gamma, window);
    let mean = |(s, n): (f64, usize)| (n > 0).then(|| s / n as f64);
    let share = |w: &Window, key: &str| {
        100.0 * w.acted.get(key).copied().unwrap_or(0) as f64 / w.steps.max(1) as f64
    };
    let per_window = |f: &dyn Fn(&Window) -> Option<f64>| -> Vec<(u64, f64)> {
        agg.iter()
            .filter_map(|(&k, w)| f(w).map(|v| (k, v)))
            .collect()
    };

    let mut phases: Vec<String> = agg
        .values()
        .flat_map(|w| w.episodes.keys().cloned())
        .collect();
    phases.sort();
    phases.dedup();
    let success = phases
        .iter()
        .map(|p| {
            let points = per_window(&|w| {
                let (n, s) = *w.episodes.get(p)?;
                (n > 0).then(|| 100.0 * s as f64 / n as f64)
            });
            series(p.clone(), p.clone(), points)
        })
        .collect();
    let causes = ["grasp", "likelihood", "target-lost", "no-effect"]
        .iter()
        .map(|&c| {
            let points = per_window(&|w| {
                let n = w.causes.get(c).copied().unwrap_or(0);
                Some(100.0 * n as f64 / w.steps.max(1) as f64)
            });
            series(format!("{c} (% of steps)"), c, points)
        })
        .collect();
    let roles = ["target", "fixture", "decoy", "clutter", "none"]
        .iter()
        .map(|&r| series(r, r, per_window(&|w| Some(share(w, r)))))
        .collect();
    vec![
        Panel {
            title: format!("grasp success per phase ({window}-iteration windows)"),
            tag: "success",
            y_label: "%",
            series: success,
        },
        Panel {
            title: "learning loss".into(),
            tag: "learning",
            y_label: "loss",
            series: vec![series("loss", "loss", per_window(&|w| mean(w.loss)))],
        },
        Panel {
            title: "Q against the observed return".into(),
            tag: "value",
            y_label: "value",
            series: vec![
                series(
                    "Q of greedy choices",
                    "q_greedy",
                    per_window(&|w| mean(w.q)),
                ),
                series(
                    "their discounted return",
                    "observed_return",
                    per_window(&|w| mean(w.ret)),
                ),
            ],
        },
        Panel {
            title: "reward by cause".into(),
            tag: "reward_cause",
            y_label: "% of steps",
            series: causes,
        },
        Panel {
            title: "object acted on (ground truth)".into(),
            tag: "acted_on",
            y_label: "% of steps",
            series: roles,
        },
        Panel {
            title: "exploration".into(),
            tag: "exploration",
            y_label: "%",
            series: vec![
                series("ε (%)", "epsilon", per_window(&|w| Some(100.0 * w.epsilon))),
                series(
                    "refused (% of steps)",
                    "refused",
                    per_window(&|w| Some(share(w, "refused"))),
                ),
            ],
        },
    ]
}

/// Draws the curves of `metrics.csv` into `out` (a PNG), in windows of `window` iterations;
/// `gamma` discounts the observed returns.
pub fn write_learning_curves(csv: &Path, out: &Path, gamma: f64, window: u64) -> Result<()> {
    draw_png(&read_rows(csv)?, out, gamma, window)
}

/// `learning-curves.png` and the new TensorBoard windows of one `metrics.csv`, read once:
/// what training does at every checkpoint. Each result is its own: a failure of one does
/// not keep the other from being written.
pub fn write_curves_and_tensorboard(
    csv: &Path,
    png: &Path,
    tensorboard: &Path,
    gamma: f64,
    window: u64,
    finished: bool,
) -> Result<(Result<()>, Result<Option<std::path::PathBuf>>)> {
    let rows = read_rows(csv)?;
    Ok((
        draw_png(&rows, png, gamma, window),
        tensorboard_from(&rows, tensorboard, gamma, window, finished),
    ))
}

fn draw_png(rows: &[Row], out: &Path, gamma: f64, window: u64) -> Result<()> {
    register_font()?;
    let window = window.max(1);
    let x_max = rows.last().map_or(1.0, |r| r.iteration as f64 + 1.0);
    let x = |w: u64| ((w * window) as f64 + window as f64 / 2.0).min(x_max);
    let root = BitMapBackend::new(out, (1400, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(drawing(out))?;
    let areas = root.split_evenly((3, 2));
    for (area, p) in areas.iter().zip(panels(rows, gamma, window)) {
        let lines: Vec<(String, Vec<(f64, f64)>)> = p
            .series
            .into_iter()
            .map(|s| (s.label, s.points.iter().map(|&(k, v)| (x(k), v)).collect()))
            .collect();
        panel(out, area, &p.title, p.y_label, x_max, &lines)?;
    }
    root.present().map_err(|e| TrainingError::Draw {
        path: out.to_owned(),
        reason: e.to_string(),
    })?;
    Ok(())
}

/// The prefix of the event files [`write_tensorboard`] writes; the iteration that ends the
/// file's last window follows it (so TensorBoard, which reads a directory's files in name
/// order, reads them in training order).
const EVENTS_PREFIX: &str = "events.out.tfevents.";
const EVENTS_SUFFIX: &str = ".fa-ddqn";

/// The step (iterations done) at which each written file ends, read from the names of
/// `dir`'s event files.
fn written_until(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name();
            name.to_str()?
                .strip_prefix(EVENTS_PREFIX)?
                .strip_suffix(EVENTS_SUFFIX)?
                .parse::<u64>()
                .ok()
        })
        .max()
        .unwrap_or(0)
}

/// Writes the curves' scalars (the same series as [`write_learning_curves`], tagged
/// `panel/series`, at the step that ends each window) as TensorBoard event files into
/// `dir`. Each call adds one file with the windows completed since the last call (all
/// windows, the last partial one too, when `finished`); files are written whole and renamed
/// into place, so a TensorBoard watching the directory never reads half a file. Returns
/// the new file, if there was anything to write.
pub fn write_tensorboard(
    csv: &Path,
    dir: &Path,
    gamma: f64,
    window: u64,
    finished: bool,
) -> Result<Option<std::path::PathBuf>> {
    tensorboard_from(&read_rows(csv)?, dir, gamma, window, finished)
}

fn tensorboard_from(
    rows: &[Row],
    dir: &Path,
    gamma: f64,
    window: u64,
    finished: bool,
) -> Result<Option<std::path::PathBuf>> {
    let window = window.max(1);
    let Some(done) = rows.last().map(|r| r.iteration + 1) else {
        return Ok(None);
    };
    let from = written_until(dir);
    let end_of = |k: u64| ((k + 1) * window).min(done);
    let wanted = |k: u64| {
        let end = end_of(k);
        end > from && (finished || (k + 1) * window <= done)
    };
    let mut scalars: Vec<(u64, String, f64)> = panels(rows, gamma, window)
        .into_iter()
        .flat_map(|p| {
            p.series.into_iter().flat_map(move |s| {
                let tag = format!("{}/{}", p.tag, s.tag);
                s.points.into_iter().map(move |(k, v)| (k, tag.clone(), v))
            })
        })
        .filter(|(k, _, _)| wanted(*k))
        .map(|(k, tag, v)| (end_of(k), tag, v))
        .collect();
    let Some(last) = scalars.iter().map(|s| s.0).max() else {
        return Ok(None);
    };
    scalars.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    std::fs::create_dir_all(dir).io("create", dir)?;
    let path = dir.join(format!("{EVENTS_PREFIX}{last:010}{EVENTS_SUFFIX}"));
    let tmp = dir.join(format!(".{last:010}.tmp"));
    let write = || -> std::io::Result<()> {
        let file = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        let mut writer = syntaxdot_summary::SummaryWriter::new(file)?;
        for (step, tag, value) in &scalars {
            // TensorBoard's steps are i64; an iteration count fits.
            let step = i64::try_from(*step).unwrap_or(i64::MAX);
            writer.write_scalar(tag.as_str(), step, *value as f32)?;
        }
        Ok(())
    };
    write().io("write", &tmp)?;
    std::fs::rename(&tmp, &path).io("write", &path)?;
    Ok(Some(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(iteration: u64, episode: u64, reward: f64, end: bool) -> Row {
        Row {
            iteration,
            episode,
            reward,
            end,
            ..Row::default()
        }
    }

    #[test]
    fn returns_are_discounted_within_an_episode_only() {
        let rows = [
            row(0, 1, 0.0, false),
            row(1, 1, 1.0, true),
            row(2, 2, 0.0, false),
            row(3, 2, 0.5, false),
        ];
        let g = returns(&rows, 0.5);
        assert_eq!(g, vec![0.5, 1.0, 0.25, 0.5]);
    }

    #[test]
    fn a_png_is_written_from_a_metrics_file() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("metrics.csv");
        let mut text = String::from(
            "iteration,scenes,epsilon,episode,step,reward,explored,end,grasp_success,reward_cause,acted_on,q_chosen,loss,grad_norm,mean_q,replay_size,recent_success,elapsed_s\n",
        );
        for i in 0..40u64 {
            let end = i % 4 == 3;
            let success = end && i % 8 == 7;
            text.push_str(&format!(
                "{i},phase{},0.5,{},{},{},false,{},{},{},target,0.3,0.01,1.0,0.2,{i},0.5,1.0\n",
                1 + i / 20,
                i / 4 + 1,
                i % 4 + 1,
                if success { 1.0 } else { 0.0 },
                if end { "step-limit" } else { "" },
                success,
                if success { "grasp" } else { "none" },
            ));
        }
        std::fs::write(&csv, text).unwrap();
        let png = dir.path().join("learning-curves.png");
        write_learning_curves(&csv, &png, 0.95, 10).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let err = write_learning_curves(&dir.path().join("missing.csv"), &png, 0.95, 10)
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.csv"), "{err}");
    }

    fn metrics(rows: u64) -> String {
        let mut text = String::from(
            "iteration,scenes,epsilon,episode,step,reward,explored,end,grasp_success,reward_cause,acted_on\n",
        );
        for i in 0..rows {
            let end = i % 2 == 1;
            text.push_str(&format!(
                "{i},phase1,0.5,{},1,{},false,{},{end},{},target\n",
                i / 2 + 1,
                if end { 1.0 } else { 0.0 },
                if end { "grasp-success" } else { "" },
                if end { "grasp" } else { "none" },
            ));
        }
        text
    }

    fn event_files(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn tensorboard_files_hold_each_window_once_in_training_order() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("metrics.csv");
        let tb = dir.path().join("tensorboard");
        // 7 iterations, windows of 3: windows 0 and 1 are complete, 2 is not.
        std::fs::write(&csv, metrics(7)).unwrap();
        let first = write_tensorboard(&csv, &tb, 0.95, 3, false)
            .unwrap()
            .unwrap();
        assert!(first.ends_with("events.out.tfevents.0000000006.fa-ddqn"));
        // Nothing new: no file.
        assert!(
            write_tensorboard(&csv, &tb, 0.95, 3, false)
                .unwrap()
                .is_none()
        );
        // Finished: the partial window, up to iteration 7.
        let last = write_tensorboard(&csv, &tb, 0.95, 3, true)
            .unwrap()
            .unwrap();
        assert!(last.ends_with("events.out.tfevents.0000000007.fa-ddqn"));
        assert_eq!(
            event_files(&tb),
            [
                "events.out.tfevents.0000000006.fa-ddqn",
                "events.out.tfevents.0000000007.fa-ddqn"
            ]
        );
        // The later file is smaller (one window against two) and both are framed records:
        // the first record's length field (u64 LE) matches what follows it.
        let bytes = std::fs::read(&first).unwrap();
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert!(bytes.len() > 8 + 4 + len + 4);
        assert!(std::fs::metadata(&last).unwrap().len() < bytes.len() as u64);
        // A run without rows writes nothing.
        let empty = dir.path().join("empty.csv");
        std::fs::write(
            &empty,
            "iteration,scenes,epsilon,episode,reward,end,grasp_success\n",
        )
        .unwrap();
        assert!(
            write_tensorboard(&empty, &dir.path().join("tb2"), 0.95, 3, true)
                .unwrap()
                .is_none()
        );
    }
}
