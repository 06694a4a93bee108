//! Learning curves of a run: `learning-curves.png` beside `metrics.csv`, drawn with
//! `plotters` (fonts from the `dejavu` crate, so nothing is read from the system).
//!
//! Six panels over the iterations, in windows of `window` iterations:
//! grasp success per curriculum phase (episodes ending in the window), the learning loss,
//! the acting network's Q-value of its greedy choices against the discounted return those
//! steps then earned (no bootstrap at a step limit), the reward by cause, the ground-truth
//! role of the object acted on, and ε with the share of refused actions.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;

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

const FONT: &str = "sans-serif";

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| anyhow!("the embedded DejaVu font does not load"));
    });
    result
}

fn read_rows(csv: &Path) -> Result<Vec<Row>> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("cannot read `{}`", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("`{}` is empty", csv.display()))?
        .split(',')
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let need = |name: &str| {
        col(name).with_context(|| format!("`{}` has no `{name}` column", csv.display()))
    };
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
                .with_context(|| format!("`{}` row {}: bad iteration", csv.display(), n + 2))?,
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

type Series = (String, Vec<(f64, f64)>);

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    x_max: f64,
    series: &[Series],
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
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("iteration")
        .y_desc(y_label)
        .label_style((FONT, 12))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?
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
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Draws the curves of `metrics.csv` into `out` (a PNG), in windows of `window` iterations;
/// `gamma` discounts the observed returns.
pub fn write_learning_curves(csv: &Path, out: &Path, gamma: f64, window: u64) -> Result<()> {
    register_font()?;
    let rows = read_rows(csv)?;
    let window = window.max(1);
    let agg = windows(&rows, gamma, window);
    let x_max = rows.last().map_or(1.0, |r| r.iteration as f64 + 1.0);
    let x = |w: u64| ((w * window) as f64 + window as f64 / 2.0).min(x_max);
    let mean = |(s, n): (f64, usize)| (n > 0).then(|| s / n as f64);
    let share = |w: &Window, key: &str| {
        100.0 * w.acted.get(key).copied().unwrap_or(0) as f64 / w.steps.max(1) as f64
    };

    let mut phases: Vec<String> = agg
        .values()
        .flat_map(|w| w.episodes.keys().cloned())
        .collect();
    phases.sort();
    phases.dedup();
    let success: Vec<Series> = phases
        .iter()
        .map(|p| {
            let pts = agg
                .iter()
                .filter_map(|(&k, w)| {
                    let (n, s) = *w.episodes.get(p)?;
                    (n > 0).then(|| (x(k), 100.0 * s as f64 / n as f64))
                })
                .collect();
            (p.clone(), pts)
        })
        .collect();
    let loss: Vec<Series> = vec![(
        "loss".into(),
        agg.iter()
            .filter_map(|(&k, w)| mean(w.loss).map(|v| (x(k), v)))
            .collect(),
    )];
    let q_vs_return: Vec<Series> = vec![
        (
            "Q of greedy choices".into(),
            agg.iter()
                .filter_map(|(&k, w)| mean(w.q).map(|v| (x(k), v)))
                .collect(),
        ),
        (
            "their discounted return".into(),
            agg.iter()
                .filter_map(|(&k, w)| mean(w.ret).map(|v| (x(k), v)))
                .collect(),
        ),
    ];
    let causes: Vec<Series> = ["grasp", "likelihood", "target-lost"]
        .iter()
        .map(|c| {
            (
                format!("{c} (% of steps)"),
                agg.iter()
                    .map(|(&k, w)| {
                        let n = w.causes.get(*c).copied().unwrap_or(0);
                        (x(k), 100.0 * n as f64 / w.steps.max(1) as f64)
                    })
                    .collect(),
            )
        })
        .collect();
    let roles: Vec<Series> = ["target", "fixture", "decoy", "clutter", "none"]
        .iter()
        .map(|r| {
            (
                r.to_string(),
                agg.iter().map(|(&k, w)| (x(k), share(w, r))).collect(),
            )
        })
        .collect();
    let exploration: Vec<Series> = vec![
        (
            "ε (%)".into(),
            agg.iter()
                .map(|(&k, w)| (x(k), 100.0 * w.epsilon))
                .collect(),
        ),
        (
            "refused (% of steps)".into(),
            agg.iter()
                .map(|(&k, w)| (x(k), share(w, "refused")))
                .collect(),
        ),
    ];

    let root = BitMapBackend::new(out, (1400, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((3, 2));
    let title = format!("grasp success per phase ({window}-iteration windows)");
    panel(&areas[0], &title, "%", x_max, &success)?;
    panel(&areas[1], "learning loss", "loss", x_max, &loss)?;
    panel(
        &areas[2],
        "Q against the observed return",
        "value",
        x_max,
        &q_vs_return,
    )?;
    panel(&areas[3], "reward by cause", "% of steps", x_max, &causes)?;
    panel(
        &areas[4],
        "object acted on (ground truth)",
        "% of steps",
        x_max,
        &roles,
    )?;
    panel(&areas[5], "exploration", "%", x_max, &exploration)?;
    root.present()
        .with_context(|| format!("cannot write `{}`", out.display()))?;
    Ok(())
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
                if end { "step limit reached" } else { "" },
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
}
