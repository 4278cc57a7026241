//! Comparison reports: the table that puts algorithms side by side on the *tail* of their episode
//! cost, its CSV and JSON files, and PNG plots (learning curves, cost distributions).
//!
//! The main job (`examples/mean_vs_cvar.rs`) and the command-line tool build their output from
//! these pieces:
//!
//! | item | what |
//! |---|---|
//! | [`Episodes`] | the per-episode returns, costs and crash flags of an evaluation; pooled over seeds with [`Episodes::pooled`] |
//! | [`ComparisonRow`] | one algorithm (one seed, or all seeds pooled): return with its interval, [`TailStats`] of the cost, crash rate |
//! | [`ComparisonTable`] | the rows under one [`TailStatsConfig`]: [`markdown`](ComparisonTable::markdown), [`csv`](ComparisonTable::csv), [`write_json`](ComparisonTable::write_json) |
//! | [`LearningCurve`] | one metric of `progress.csv` rows over the steps, mean over seeds |
//! | [`plot_learning_curves`] | panels of learning curves (e.g. return, mean cost, CVaR of cost), the limit marked |
//! | [`plot_cost_distribution`] | per-algorithm histograms of episode cost (log counts) with the limit, the mean and the CVaR marked |
//! | [`plot_cost_tail`] | the empirical survival function P(C > c) of each algorithm on a log scale |
//!
//! ## Table columns
//! | column | meaning |
//! |---|---|
//! | `algorithm`, `constraint` | what was trained, and what it constrains (`E[C] ≤ d`, `CVaR_0.1[C] ≤ d`) |
//! | `seed` | the training seed, or `all` for the pooled row (every evaluation episode of every seed) |
//! | `episodes` | evaluation episodes behind the row |
//! | `return` | mean episode return ± half the width of its percentile-bootstrap interval (normal interval 1.96·s/√n without resamples) |
//! | `mean cost` | mean episode cost |
//! | `VaR_a`, `CVaR_a` | value at risk and conditional value at risk of the episode cost at each tail fraction a of the config |
//! | `max cost` | the largest episode cost |
//! | `P(C > d)` | fraction of episodes whose cost exceeds the limit d (strictly) |
//! | `crash rate` | fraction of episodes that ended in a crash |
//!
//! The CSV has the same rows with machine-readable keys and full precision: `algorithm`,
//! `constraint`, `seed` (empty for the pooled row), `episodes`, `ret_mean`, `ret_std`,
//! `ret_ci_lo`, `ret_ci_hi`, `cost_mean`, `cost_std`, then `cost_var{pct}` and `cost_cvar{pct}`
//! per level (`pct` as in [`RiskLevel::percent`]: 0.1 → `10`), `cost_max`, `cost_p_exceed`,
//! `crash_rate`.
//!
//! ## Fonts
//! The plots draw text with plotters' `ab_glyph` backend and the DejaVu Sans font bundled in
//! `assets/fonts/` (Bitstream Vera licence, see `assets/fonts/LICENSE`), registered on first use:
//! no system font, fontconfig or freetype is needed.

use crate::eval::EvalReport;
use crate::risk::{RiskLevel, TailStats, TailStatsConfig};
use crate::train::Row;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// The bundled DejaVu Sans (see the module documentation).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// The family name the plots ask for.
const FAMILY: &str = "sans-serif";

/// Per-episode outcomes of an evaluation: the data behind a [`ComparisonRow`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Episodes {
    /// The return (sum of the task's true reward) of each episode.
    pub returns: Vec<f64>,
    /// The cost of each episode.
    pub costs: Vec<f64>,
    /// Whether each episode ended in a crash.
    pub crashed: Vec<bool>,
}

impl Episodes {
    /// The episodes of an evaluation report.
    pub fn from_report(report: &EvalReport) -> Self {
        Self { returns: report.returns.clone(), costs: report.costs.clone(), crashed: report.crashed.clone() }
    }

    /// All the episodes of `parts`, in order (the evaluations of several seeds, pooled).
    pub fn pooled<'a>(parts: impl IntoIterator<Item = &'a Episodes>) -> Self {
        let mut out = Self::default();
        for p in parts {
            out.returns.extend_from_slice(&p.returns);
            out.costs.extend_from_slice(&p.costs);
            out.crashed.extend_from_slice(&p.crashed);
        }
        out
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.costs.len()
    }

    /// Whether there are no episodes.
    pub fn is_empty(&self) -> bool {
        self.costs.is_empty()
    }

    /// Fraction of episodes that crashed (0 for no episodes).
    pub fn crash_rate(&self) -> f64 {
        self.crashed.iter().filter(|c| **c).count() as f64 / self.crashed.len().max(1) as f64
    }

    fn validate(&self) -> Result<()> {
        if self.is_empty() {
            return Err(Error::InvalidArgument("a comparison row needs at least one episode".into()));
        }
        if self.returns.len() != self.costs.len() || self.crashed.len() != self.costs.len() {
            return Err(Error::Shape(format!(
                "episodes: {} returns, {} costs and {} crash flags must have one length",
                self.returns.len(),
                self.costs.len(),
                self.crashed.len()
            )));
        }
        Ok(())
    }
}

/// One row of a [`ComparisonTable`]: an algorithm's evaluation, for one seed or pooled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComparisonRow {
    /// The algorithm's name (`SAC-Lagrangian`).
    pub algorithm: String,
    /// What it constrains (`E[C] ≤ 10`).
    pub constraint: String,
    /// The training seed; `None` for the row that pools every seed.
    pub seed: Option<u64>,
    /// Evaluation episodes behind the row.
    pub episodes: usize,
    /// Statistics of the episode return (mean and its interval matter).
    pub ret: TailStats,
    /// Tail statistics of the episode cost.
    pub cost: TailStats,
    /// Fraction of episodes that ended in a crash.
    pub crash_rate: f64,
}

impl ComparisonRow {
    /// The half width of the return's interval: half the bootstrap interval, or 1.96·s/√n.
    pub fn return_half_width(&self) -> f64 {
        match self.ret.mean_ci {
            Some(ci) => 0.5 * (ci.hi - ci.lo),
            None => 1.96 * self.ret.std / (self.ret.n.max(1) as f64).sqrt(),
        }
    }
}

/// Algorithms side by side on the tail of their episode cost. See the module documentation for
/// the columns.
///
/// ```
/// use tailsafe::report::{ComparisonTable, Episodes};
/// use tailsafe::risk::{RiskLevel, TailStatsConfig};
/// let tail = TailStatsConfig {
///     levels: vec![RiskLevel::new(0.1)?],
///     limit: Some(10.0),
///     bootstrap_resamples: 0,
///     ..TailStatsConfig::default()
/// };
/// let mut table = ComparisonTable::new(tail)?;
/// let careful = Episodes { returns: vec![150.0; 10], costs: vec![0.0; 10], crashed: vec![false; 10] };
/// let mut costs = vec![0.0; 10];
/// costs[0] = 50.0; // one crash in ten episodes: mean 5 (within the limit), CVaR_0.1 50
/// let daring = Episodes { returns: vec![220.0; 10], costs, crashed: (0..10).map(|i| i == 0).collect() };
/// table.add("SAC-Lagrangian", "E[C] ≤ 10", None, &daring)?;
/// table.add("WCSAC", "CVaR_0.1[C] ≤ 10", None, &careful)?;
/// assert_eq!(table.rows[0].cost.mean, 5.0);
/// assert_eq!(table.rows[0].cost.cvar(0.1), Some(50.0));
/// println!("{}", table.markdown());
/// assert!(table.csv().starts_with("algorithm,constraint,seed,episodes,ret_mean"));
/// # Ok::<(), tailsafe::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComparisonTable {
    /// How every row's statistics are computed: the levels, the limit d, the bootstrap.
    pub tail: TailStatsConfig,
    /// The rows, in the order they were added.
    pub rows: Vec<ComparisonRow>,
}

impl ComparisonTable {
    /// An empty table whose rows use `tail` (validated).
    pub fn new(tail: TailStatsConfig) -> Result<Self> {
        tail.validate()?;
        Ok(Self { tail, rows: Vec::new() })
    }

    /// Compute and append the row of `episodes`; errors on no episodes, mismatched lengths or a
    /// non-finite value.
    pub fn add(
        &mut self,
        algorithm: &str,
        constraint: &str,
        seed: Option<u64>,
        episodes: &Episodes,
    ) -> Result<&ComparisonRow> {
        episodes.validate()?;
        let ret_cfg = TailStatsConfig { limit: None, ..self.tail.clone() };
        let row = ComparisonRow {
            algorithm: algorithm.to_string(),
            constraint: constraint.to_string(),
            seed,
            episodes: episodes.len(),
            ret: TailStats::compute(&episodes.returns, &ret_cfg)?,
            cost: TailStats::compute(&episodes.costs, &self.tail)?,
            crash_rate: episodes.crash_rate(),
        };
        self.rows.push(row);
        Ok(&self.rows[self.rows.len() - 1])
    }

    /// The pooled row (`seed` = `None`) of `algorithm`, if there is one.
    pub fn pooled(&self, algorithm: &str) -> Option<&ComparisonRow> {
        self.rows.iter().find(|r| r.algorithm == algorithm && r.seed.is_none())
    }

    fn levels(&self) -> &[RiskLevel] {
        &self.tail.levels
    }

    fn limit_label(&self) -> String {
        self.tail.limit.map_or_else(|| "P(C > d)".to_string(), |d| format!("P(C > {d})"))
    }

    /// The table's header and cells, formatted for people.
    fn cells(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let mut header: Vec<String> =
            ["algorithm", "constraint", "seed", "episodes", "return", "mean cost"].map(String::from).to_vec();
        for a in self.levels() {
            header.push(format!("VaR_{a}"));
            header.push(format!("CVaR_{a}"));
        }
        header.extend([String::from("max cost"), self.limit_label(), String::from("crash rate")]);
        let rows = self
            .rows
            .iter()
            .map(|r| {
                let mut cells = vec![
                    r.algorithm.clone(),
                    r.constraint.clone(),
                    r.seed.map_or_else(|| "all".to_string(), |s| s.to_string()),
                    r.episodes.to_string(),
                    format!("{:.1} ± {:.1}", r.ret.mean, r.return_half_width()),
                    format!("{:.2}", r.cost.mean),
                ];
                for a in self.levels() {
                    let l = r.cost.level(a.get());
                    cells.push(l.map_or_else(|| "-".into(), |l| format!("{:.2}", l.var)));
                    cells.push(l.map_or_else(|| "-".into(), |l| format!("{:.2}", l.cvar)));
                }
                cells.push(format!("{:.1}", r.cost.max));
                cells.push(r.cost.p_exceed.map_or_else(|| "-".into(), |p| format!("{p:.3}")));
                cells.push(format!("{:.3}", r.crash_rate));
                cells
            })
            .collect();
        (header, rows)
    }

    /// A Markdown table, columns padded to a common width so that it also reads as plain text.
    /// Text columns are left-aligned, numbers right-aligned.
    pub fn markdown(&self) -> String {
        let (header, rows) = self.cells();
        let width = |j: usize| {
            rows.iter().map(|r| r[j].chars().count()).chain([header[j].chars().count()]).max().unwrap_or(0).max(3)
        };
        let widths: Vec<usize> = (0..header.len()).map(width).collect();
        let text_columns = 2;
        let line = |cells: &[String]| {
            let mut s = String::from("|");
            for (j, (c, w)) in cells.iter().zip(&widths).enumerate() {
                let pad = w - c.chars().count();
                if j < text_columns {
                    let _ = write!(s, " {c}{} |", " ".repeat(pad));
                } else {
                    let _ = write!(s, " {}{c} |", " ".repeat(pad));
                }
            }
            s
        };
        let mut out = line(&header);
        out.push('\n');
        out.push('|');
        for (j, w) in widths.iter().enumerate() {
            let dashes = "-".repeat(*w);
            if j < text_columns {
                let _ = write!(out, " {dashes} |");
            } else {
                let _ = write!(out, " {}: |", &dashes[1..]);
            }
        }
        for r in &rows {
            out.push('\n');
            out.push_str(&line(r));
        }
        out.push('\n');
        out
    }

    /// The CSV header (see the module documentation for the keys).
    pub fn csv_header(&self) -> Vec<String> {
        let mut h: Vec<String> = [
            "algorithm",
            "constraint",
            "seed",
            "episodes",
            "ret_mean",
            "ret_std",
            "ret_ci_lo",
            "ret_ci_hi",
            "cost_mean",
            "cost_std",
        ]
        .map(String::from)
        .to_vec();
        for a in self.levels() {
            h.push(format!("cost_var{}", a.percent()));
            h.push(format!("cost_cvar{}", a.percent()));
        }
        h.extend(["cost_max", "cost_p_exceed", "crash_rate"].map(String::from));
        h
    }

    /// The rows as CSV (RFC 4180 quoting; numbers in full precision; an empty cell for a missing
    /// value such as the seed of the pooled row).
    pub fn csv(&self) -> String {
        let mut out = self.csv_header().join(",");
        out.push('\n');
        let num = |x: f64| format!("{x}");
        for r in &self.rows {
            let half = r.return_half_width();
            let (lo, hi) = r.ret.mean_ci.map_or((r.ret.mean - half, r.ret.mean + half), |ci| (ci.lo, ci.hi));
            let mut cells = vec![
                csv_field(&r.algorithm),
                csv_field(&r.constraint),
                r.seed.map_or_else(String::new, |s| s.to_string()),
                r.episodes.to_string(),
                num(r.ret.mean),
                num(r.ret.std),
                num(lo),
                num(hi),
                num(r.cost.mean),
                num(r.cost.std),
            ];
            for a in self.levels() {
                let l = r.cost.level(a.get());
                cells.push(l.map_or_else(String::new, |l| num(l.var)));
                cells.push(l.map_or_else(String::new, |l| num(l.cvar)));
            }
            cells.push(num(r.cost.max));
            cells.push(r.cost.p_exceed.map_or_else(String::new, num));
            cells.push(num(r.crash_rate));
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }

    /// Write [`Self::csv`] to `path`.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::checkpoint::write_atomic(path, self.csv().as_bytes())
    }

    /// Write `path` as JSON: `{"meta": meta, "tail": …, "rows": [...], "episodes": {label: {returns, costs, crashed}}}`,
    /// with `episodes` the per-episode data of each algorithm (pooled over its seeds) and `meta`
    /// whatever describes the run (environment, steps, seeds).
    pub fn write_json(&self, path: &Path, episodes: &[(String, Episodes)], meta: serde_json::Value) -> Result<()> {
        let episodes: serde_json::Map<String, serde_json::Value> =
            episodes.iter().map(|(k, e)| Ok((k.clone(), serde_json::to_value(e)?))).collect::<Result<_>>()?;
        let doc = serde_json::json!({
            "meta": meta,
            "tail": self.tail,
            "rows": self.rows,
            "episodes": episodes,
        });
        crate::checkpoint::write_atomic(path, &serde_json::to_vec_pretty(&doc)?)
    }
}

/// A CSV field, quoted when it holds a comma, a quote or a line break (RFC 4180).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// One metric of a training log over the steps: the mean over seeds, and each seed's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearningCurve {
    /// The legend label (the algorithm).
    pub label: String,
    /// The steps at which every seed has a value.
    pub steps: Vec<f64>,
    /// The mean over seeds at each step.
    pub mean: Vec<f64>,
    /// Each seed's values at the same steps.
    pub per_seed: Vec<Vec<f64>>,
}

impl LearningCurve {
    /// The curve of column `key` of `runs` (each run's `progress.csv` rows, with a `steps`
    /// column): the steps that every run logged, in order, and the mean over runs of the
    /// finite values there. Errors if there is no run, or no step that all runs share with a value.
    pub fn from_runs(label: &str, runs: &[&[Row]], key: &str) -> Result<Self> {
        let get = |row: &Row, k: &str| row.iter().find(|(c, _)| c == k).map(|(_, v)| *v);
        let first = runs.first().ok_or_else(|| Error::InvalidArgument(format!("{label}: no runs for {key}")))?;
        let mut steps = Vec::new();
        let mut per_seed: Vec<Vec<f64>> = vec![Vec::new(); runs.len()];
        for row in first.iter() {
            let Some(step) = get(row, "steps") else { continue };
            let values: Vec<Option<f64>> = runs
                .iter()
                .map(|run| {
                    run.iter()
                        .find(|r| get(r, "steps") == Some(step))
                        .and_then(|r| get(r, key))
                        .filter(|v| v.is_finite())
                })
                .collect();
            if values.iter().all(Option::is_some) {
                steps.push(step);
                for (s, v) in per_seed.iter_mut().zip(values) {
                    s.push(v.unwrap_or(f64::NAN));
                }
            }
        }
        if steps.is_empty() {
            return Err(Error::InvalidArgument(format!("{label}: no step where every run logged {key}")));
        }
        let mean = (0..steps.len()).map(|i| per_seed.iter().map(|s| s[i]).sum::<f64>() / runs.len() as f64).collect();
        Ok(Self { label: label.to_string(), steps, mean, per_seed })
    }
}

/// One panel of [`plot_learning_curves`]: a title, the y label, its curves and an optional
/// horizontal reference line (such as the cost limit) with its legend text.
#[derive(Clone, Debug, PartialEq)]
pub struct CurvePanel {
    /// The panel's title.
    pub title: String,
    /// The y-axis label.
    pub y_label: String,
    /// The curves (one per algorithm; colours follow the order).
    pub curves: Vec<LearningCurve>,
    /// A horizontal line (value, legend text), dashed.
    pub reference: Option<(f64, String)>,
}

/// The colour of series `i` (a colour-blind-safe palette: Okabe & Ito 2008).
pub fn series_color(i: usize) -> RGBColor {
    const PALETTE: [RGBColor; 7] = [
        RGBColor(0, 114, 178),
        RGBColor(213, 94, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(0, 0, 0),
    ];
    PALETTE[i % PALETTE.len()]
}

/// Register the bundled font once (plotters' ab_glyph backend has no font otherwise).
fn ensure_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(Error::InvalidArgument("the bundled font DejaVuSans.ttf could not be parsed".into())) }
}

/// A plotting error as an I/O error on `path` (drawing ends in writing the file).
fn plot_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(path, std::io::Error::other(format!("plotting failed: {e}")))
}

/// A nice bound for an axis: the value rounded up to 1, 2 or 5 × 10^k (at least `min`).
fn nice_ceil(x: f64, min: f64) -> f64 {
    if !(x.is_finite() && x > min) {
        return min;
    }
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * p).find(|v| *v >= x).unwrap_or(10.0 * p)
}

/// An axis tick: no decimals on an axis spanning more than 10 units, else up to 2.
fn tick(v: f64, span: f64) -> String {
    if span > 10.0 {
        format!("{v:.0}")
    } else if span > 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Plot `panels` side by side (one row) into a PNG of `width` × `height` pixels at `path`: each
/// curve's mean over seeds as a thick line over its seeds' thin lines, x = environment steps.
pub fn plot_learning_curves(path: &Path, title: &str, panels: &[CurvePanel], size: (u32, u32)) -> Result<()> {
    ensure_font()?;
    if panels.is_empty() {
        return Err(Error::InvalidArgument("plot_learning_curves: no panels".into()));
    }
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let root = root.titled(title, (FAMILY, 26)).map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((1, panels.len()));
    for (panel, area) in panels.iter().zip(&areas) {
        draw_curve_panel(area, panel).map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

fn draw_curve_panel(area: &DrawingArea<BitMapBackend<'_>, Shift>, panel: &CurvePanel) -> DrawResult {
    let all_x = panel.curves.iter().flat_map(|c| c.steps.iter().copied());
    let x_max = all_x.fold(1.0f64, f64::max);
    let ys = panel.curves.iter().flat_map(|c| c.per_seed.iter().flatten().chain(&c.mean).copied());
    let ys: Vec<f64> = ys.chain(panel.reference.iter().map(|r| r.0)).filter(|v| v.is_finite()).collect();
    let (mut y_min, mut y_max) =
        ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if !y_min.is_finite() {
        (y_min, y_max) = (0.0, 1.0);
    }
    let pad = ((y_max - y_min) * 0.05).max(1e-6);
    let (y_lo, y_hi) = (if y_min >= 0.0 { 0.0 } else { y_min - pad }, y_max + pad);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FAMILY, 20))
        .margin(12)
        .margin_right(30)
        .x_label_area_size(42)
        .y_label_area_size(58)
        .build_cartesian_2d(0.0..x_max, y_lo..y_hi)?;
    let y_span = y_hi - y_lo;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(&panel.y_label)
        .x_labels(6)
        .x_label_formatter(&|x| if *x >= 1000.0 { format!("{:.0}k", x / 1000.0) } else { format!("{x:.0}") })
        .y_label_formatter(&|y| tick(*y, y_span))
        .label_style((FAMILY, 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (i, c) in panel.curves.iter().enumerate() {
        let color = series_color(i);
        for seed in &c.per_seed {
            chart.draw_series(LineSeries::new(c.steps.iter().copied().zip(seed.iter().copied()), color.mix(0.3)))?;
        }
        chart
            .draw_series(LineSeries::new(c.steps.iter().copied().zip(c.mean.iter().copied()), color.stroke_width(3)))?
            .label(format!("{} (mean of {})", c.label, c.per_seed.len()))
            .legend(legend_line(color.stroke_width(3)));
    }
    if let Some((value, label)) = &panel.reference {
        chart
            .draw_series(DashedLineSeries::new([(0.0, *value), (x_max, *value)], 8, 5, BLACK.stroke_width(2)))?
            .label(label.as_str())
            .legend(legend_line(BLACK.stroke_width(2)));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// A legend entry: a short line drawn in `style`.
fn legend_line(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style)
}

/// Draw the chart's legend at `position`, in the style of every tailsafe plot.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .position(position)
        .draw()
}

/// One algorithm's episode costs, for the distribution plots.
#[derive(Clone, Debug, PartialEq)]
pub struct CostSample {
    /// The legend label (the algorithm).
    pub label: String,
    /// The episode costs.
    pub costs: Vec<f64>,
}

/// The mean and CVaR at tail fraction `alpha` of `costs` (errors name a bad value).
fn mean_and_cvar(costs: &[f64], alpha: f64) -> Result<(f64, f64)> {
    let cfg = TailStatsConfig { levels: vec![RiskLevel::new(alpha)?], bootstrap_resamples: 0, ..Default::default() };
    let s = TailStats::compute(costs, &cfg)?;
    Ok((s.mean, s.levels[0].cvar))
}

/// One histogram of episode cost per algorithm (stacked, a shared x axis; counts on a log scale,
/// so that the rare crash episodes show), each with the limit `limit` (dashed black), the mean
/// (dashed) and the CVaR at tail fraction `alpha` (solid red) marked.
pub fn plot_cost_distribution(path: &Path, samples: &[CostSample], limit: f64, alpha: f64, width: u32) -> Result<()> {
    ensure_font()?;
    if samples.is_empty() || samples.iter().any(|s| s.costs.is_empty()) {
        return Err(Error::InvalidArgument("plot_cost_distribution: every sample needs episodes".into()));
    }
    let stats: Vec<(f64, f64)> = samples.iter().map(|s| mean_and_cvar(&s.costs, alpha)).collect::<Result<_>>()?;
    let x_max = samples.iter().flat_map(|s| s.costs.iter().copied()).fold(limit, f64::max);
    let x_max = nice_ceil(x_max * 1.02, 1.0);
    let bin = nice_ceil(x_max / 40.0, 1e-9);
    let bins = (x_max / bin).ceil() as usize;
    let height = 60 + 260 * samples.len() as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let root = root
        .titled(&format!("Distribution of episode cost (limit d = {limit})"), (FAMILY, 24))
        .map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((samples.len(), 1));
    for (i, (s, area)) in samples.iter().zip(&areas).enumerate() {
        let mut counts = vec![0usize; bins.max(1)];
        for &c in &s.costs {
            counts[((c / bin).floor().max(0.0) as usize).min(bins.max(1) - 1)] += 1;
        }
        let (mean, cvar) = stats[i];
        draw_histogram(area, s, &counts, bin, x_max, limit, alpha, mean, cvar, series_color(i))
            .map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

#[allow(clippy::too_many_arguments)]
fn draw_histogram(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    s: &CostSample,
    counts: &[usize],
    bin: f64,
    x_max: f64,
    limit: f64,
    alpha: f64,
    mean: f64,
    cvar: f64,
    color: RGBColor,
) -> DrawResult {
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let y_floor = 0.5;
    let y_top = nice_ceil(top * 1.5, 2.0);
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{} ({} episodes)", s.label, s.costs.len()), (FAMILY, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(58)
        .build_cartesian_2d(0.0..x_max, (y_floor..y_top).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("episode cost")
        .y_desc("episodes (log)")
        .x_label_formatter(&|x| tick(*x, x_max))
        .label_style((FAMILY, 14))
        .y_label_formatter(&|y| if *y < 1.0 { String::new() } else { format!("{y:.0}") })
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    chart.draw_series(counts.iter().enumerate().filter(|(_, n)| **n > 0).map(|(k, n)| {
        let x0 = k as f64 * bin;
        Rectangle::new([(x0, y_floor), (x0 + bin, *n as f64)], color.mix(0.75).filled())
    }))?;
    let vline = |x: f64| [(x, y_floor), (x, y_top)];
    chart
        .draw_series(DashedLineSeries::new(vline(limit), 8, 5, BLACK.stroke_width(2)))?
        .label(format!("limit d = {limit}"))
        .legend(legend_line(BLACK.stroke_width(2)));
    let mean_color = RGBColor(0, 0, 0).mix(0.6);
    chart
        .draw_series(DashedLineSeries::new(vline(mean), 3, 3, mean_color.stroke_width(2)))?
        .label(format!("mean {mean:.2}"))
        .legend(legend_line(mean_color.stroke_width(2)));
    let red = RGBColor(200, 0, 0);
    chart
        .draw_series(LineSeries::new(vline(cvar), red.stroke_width(3)))?
        .label(format!("CVaR_{alpha} {cvar:.2}"))
        .legend(legend_line(red.stroke_width(3)));
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// The empirical survival function P(C > c) of each algorithm's episode cost, on a log scale
/// (the tail made visible: where a curve crosses `alpha` is its VaR), with the limit `limit`
/// (dashed black), the level `alpha` (dotted) and each algorithm's CVaR_alpha (dashed, its colour).
pub fn plot_cost_tail(path: &Path, samples: &[CostSample], limit: f64, alpha: f64, size: (u32, u32)) -> Result<()> {
    ensure_font()?;
    if samples.is_empty() || samples.iter().any(|s| s.costs.is_empty()) {
        return Err(Error::InvalidArgument("plot_cost_tail: every sample needs episodes".into()));
    }
    let stats: Vec<(f64, f64)> = samples.iter().map(|s| mean_and_cvar(&s.costs, alpha)).collect::<Result<_>>()?;
    let x_max = nice_ceil(samples.iter().flat_map(|s| s.costs.iter().copied()).fold(limit, f64::max) * 1.02, 1.0);
    let n_max = samples.iter().map(|s| s.costs.len()).max().unwrap_or(1) as f64;
    let y_floor = 10f64.powf((0.5 / n_max).log10().floor());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let draw = || -> DrawResult {
        let mut chart = ChartBuilder::on(&root)
            .caption("Tail of the episode cost: P(C > c)", (FAMILY, 22))
            .margin(14)
            .x_label_area_size(42)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..x_max, (y_floor..1.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("episode cost c")
            .y_desc("P(C > c)")
            .x_label_formatter(&|x| tick(*x, x_max))
            .label_style((FAMILY, 14))
            .y_label_formatter(&|y| format!("{y:.0e}"))
            .draw()?;
        for (i, s) in samples.iter().enumerate() {
            let color = series_color(i);
            let mut sorted = s.costs.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len() as f64;
            // Steps of the right-continuous survival function: after the k-th smallest value,
            // (n − k)/n of the episodes cost more.
            let mut points = vec![(0.0, 1.0)];
            let mut k = 0;
            while k < sorted.len() {
                let x = sorted[k];
                let mut j = k;
                while j < sorted.len() && sorted[j] == x {
                    j += 1;
                }
                let before = (n - k as f64) / n;
                let after = (n - j as f64) / n;
                points.push((x, before));
                if after <= 0.0 {
                    points.push((x, y_floor));
                    break;
                }
                points.push((x, after));
                k = j;
            }
            let points: Vec<(f64, f64)> = points.into_iter().map(|(x, y)| (x, y.max(y_floor))).collect();
            let (mean, cvar) = stats[i];
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(3)))?
                .label(format!("{}: mean {mean:.2}, CVaR_{alpha} {cvar:.2}", s.label))
                .legend(legend_line(color.stroke_width(3)));
            chart.draw_series(DashedLineSeries::new([(cvar, y_floor), (cvar, 1.0)], 6, 4, color.stroke_width(2)))?;
        }
        chart
            .draw_series(DashedLineSeries::new([(limit, y_floor), (limit, 1.0)], 8, 5, BLACK.stroke_width(2)))?
            .label(format!("limit d = {limit}"))
            .legend(legend_line(BLACK.stroke_width(2)));
        let grey = BLACK.mix(0.5);
        chart
            .draw_series(DashedLineSeries::new([(0.0, alpha), (x_max, alpha)], 2, 4, grey.stroke_width(2)))?
            .label(format!("tail fraction {alpha} (crossing = VaR)"))
            .legend(legend_line(grey.stroke_width(2)));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    };
    draw().map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tail(resamples: usize) -> TailStatsConfig {
        TailStatsConfig {
            levels: [0.1, 0.01].into_iter().map(|a| RiskLevel::new(a).expect("a valid level")).collect(),
            limit: Some(10.0),
            bootstrap_resamples: resamples,
            ..TailStatsConfig::default()
        }
    }

    /// 100 episodes: 97 at cost 0, two at 20 (hazard), one crash at 60; returns 200 each but 100
    /// for the crash.
    fn daring() -> Episodes {
        let mut costs = vec![0.0; 100];
        costs[10] = 20.0;
        costs[20] = 20.0;
        costs[30] = 60.0;
        let mut returns = vec![200.0; 100];
        returns[30] = 100.0;
        Episodes { returns, costs, crashed: (0..100).map(|i| i == 30).collect() }
    }

    #[test]
    fn row_statistics_match_hand_computed_values() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        let r = t.add("SAC-Lagrangian", "E[C] ≤ 10", Some(3), &daring())?.clone();
        assert_eq!(r.episodes, 100);
        assert_eq!(r.cost.mean, 1.0); // (20 + 20 + 60) / 100
        // Worst 10 episodes: 60, 20, 20 and seven zeros → 100/10; the worst one: 60.
        assert_eq!(r.cost.cvar(0.1), Some(10.0));
        assert_eq!(r.cost.cvar(0.01), Some(60.0));
        assert_eq!(r.cost.max, 60.0);
        assert_eq!(r.cost.p_exceed, Some(0.03));
        assert_eq!(r.crash_rate, 0.01);
        assert_eq!(r.ret.mean, 199.0);
        // No resamples: the normal half width 1.96·s/√n. One 100 among 99 × 200: mean 199,
        // s² = (99·1² + 99²)/99 = 100, so s = 10 and the half width is 1.96·10/10.
        assert!((r.ret.std - 10.0).abs() < 1e-12, "{}", r.ret.std);
        assert!((r.return_half_width() - 1.96).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn markdown_table_has_the_columns_and_aligned_rows() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        t.add("SAC-Lagrangian", "E[C] ≤ 10", None, &daring())?;
        t.add("WCSAC", "CVaR_0.1[C] ≤ 10", Some(0), &daring())?;
        let md = t.markdown();
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 4, "{md}");
        let header: Vec<&str> = lines[0].split('|').map(str::trim).filter(|s| !s.is_empty()).collect();
        assert_eq!(
            header,
            [
                "algorithm",
                "constraint",
                "seed",
                "episodes",
                "return",
                "mean cost",
                "VaR_0.1",
                "CVaR_0.1",
                "VaR_0.01",
                "CVaR_0.01",
                "max cost",
                "P(C > 10)",
                "crash rate"
            ]
        );
        // Every line has the same width in characters: the columns are padded.
        let widths: Vec<usize> = lines.iter().map(|l| l.chars().count()).collect();
        assert!(widths.iter().all(|w| *w == widths[0]), "{widths:?}\n{md}");
        // The separator marks numeric columns right-aligned.
        assert!(lines[1].starts_with("| ---") && lines[1].ends_with(": |"), "{}", lines[1]);
        let cells: Vec<&str> = lines[2].split('|').map(str::trim).filter(|s| !s.is_empty()).collect();
        assert_eq!(cells[0], "SAC-Lagrangian");
        assert_eq!(cells[2], "all");
        assert_eq!(cells[3], "100");
        assert!(cells[4].starts_with("199.0 ± "), "{}", cells[4]);
        assert_eq!(&cells[5..], ["1.00", "0.00", "10.00", "60.00", "60.00", "60.0", "0.030", "0.010"]);
        let seed_cell = lines[3].split('|').map(str::trim).nth(3);
        assert_eq!(seed_cell, Some("0"), "{}", lines[3]);
        Ok(())
    }

    #[test]
    fn csv_has_full_precision_quoting_and_an_empty_seed_for_pooled_rows() -> Result<()> {
        let mut t = ComparisonTable::new(tail(200))?;
        t.add("WCSAC", "CVaR_0.1[C] ≤ 10, tail", None, &daring())?;
        t.add("SAC", "none", Some(7), &Episodes::pooled([&daring(), &daring()]))?;
        let csv = t.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(
            lines[0],
            "algorithm,constraint,seed,episodes,ret_mean,ret_std,ret_ci_lo,ret_ci_hi,cost_mean,cost_std,\
             cost_var10,cost_cvar10,cost_var1,cost_cvar1,cost_max,cost_p_exceed,crash_rate"
        );
        assert!(lines[1].starts_with("WCSAC,\"CVaR_0.1[C] ≤ 10, tail\",,100,199,"), "{}", lines[1]);
        assert!(lines[1].ends_with(",10,60,60,60,0.03,0.01"), "{}", lines[1]);
        // The pooled sample: twice the episodes, the same statistics.
        assert!(lines[2].starts_with("SAC,none,7,200,199,"), "{}", lines[2]);
        let ci_lo: f64 = lines[1].split(',').nth(7).unwrap_or("").parse().unwrap_or(f64::NAN);
        let ci_hi: f64 = lines[1].split(',').nth(8).unwrap_or("").parse().unwrap_or(f64::NAN);
        assert!(ci_lo <= 199.0 && 199.0 <= ci_hi, "{ci_lo} {ci_hi}");
        assert_eq!(csv_field("a\"b"), "\"a\"\"b\"");
        Ok(())
    }

    #[test]
    fn bad_episodes_are_errors_naming_the_problem() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        let err = t.add("x", "y", None, &Episodes::default()).unwrap_err();
        assert!(err.to_string().contains("at least one episode"), "{err}");
        let bad = Episodes { returns: vec![1.0], costs: vec![1.0, 2.0], crashed: vec![false, false] };
        assert!(t.add("x", "y", None, &bad).unwrap_err().to_string().contains("1 returns, 2 costs"));
        let nan = Episodes { returns: vec![1.0], costs: vec![f64::NAN], crashed: vec![false] };
        assert!(t.add("x", "y", None, &nan).is_err());
        assert!(t.rows.is_empty());
        Ok(())
    }

    #[test]
    fn learning_curve_averages_the_steps_every_run_logged() -> Result<()> {
        let row = |s: f64, v: f64| vec![("steps".to_string(), s), ("metrics/ep_cost".to_string(), v)];
        let a = vec![row(10.0, 1.0), row(20.0, 3.0), row(30.0, 5.0)];
        let b = vec![row(10.0, 3.0), row(20.0, f64::NAN), row(30.0, 7.0)];
        let c = LearningCurve::from_runs("SAC", &[&a, &b], "metrics/ep_cost")?;
        assert_eq!(c.steps, [10.0, 30.0]);
        assert_eq!(c.mean, [2.0, 6.0]);
        assert_eq!(c.per_seed, [vec![1.0, 5.0], vec![3.0, 7.0]]);
        assert!(LearningCurve::from_runs("SAC", &[&a], "metrics/nope").is_err());
        assert!(LearningCurve::from_runs("SAC", &[], "metrics/ep_cost").is_err());
        Ok(())
    }

    #[test]
    fn nice_bounds() {
        assert_eq!(nice_ceil(37.0, 1.0), 50.0);
        assert_eq!(nice_ceil(101.0, 1.0), 200.0);
        assert_eq!(nice_ceil(0.0, 1.0), 1.0);
        assert_eq!(nice_ceil(2.5, 1.0), 5.0);
        assert_eq!(tick(100.0, 200.0), "100");
        assert_eq!(tick(0.5, 2.0), "0.5");
        assert_eq!(tick(0.25, 0.5), "0.25");
    }

    #[test]
    fn plots_render_png_files_with_the_bundled_font() -> Result<()> {
        let dir = std::env::temp_dir().join(format!("tailsafe-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let samples = vec![
            CostSample { label: "SAC-Lagrangian".into(), costs: daring().costs },
            CostSample { label: "WCSAC".into(), costs: vec![0.0, 1.0, 2.0, 0.0] },
        ];
        let row = |s: f64, v: f64| vec![("steps".to_string(), s), ("metrics/ep_ret".to_string(), v)];
        let run = vec![row(0.0, 1.0), row(100.0, 4.0)];
        let curve = LearningCurve::from_runs("SAC", &[&run, &run], "metrics/ep_ret")?;
        let panel = CurvePanel {
            title: "return".into(),
            y_label: "ret".into(),
            curves: vec![curve],
            reference: Some((2.0, "d".into())),
        };
        let files = [dir.join("curves.png"), dir.join("hist.png"), dir.join("tail.png")];
        plot_learning_curves(&files[0], "test", &[panel.clone(), panel], (800, 300))?;
        plot_cost_distribution(&files[1], &samples, 10.0, 0.1, 600)?;
        plot_cost_tail(&files[2], &samples, 10.0, 0.1, (600, 400))?;
        for f in &files {
            let bytes = std::fs::read(f).map_err(|e| Error::io(f, e))?;
            assert_eq!(&bytes[1..4], b"PNG", "{}", f.display());
        }
        std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        Ok(())
    }
}
