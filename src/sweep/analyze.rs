//! `tailsafe analyze`: a sweep's finished runs, one table row per setting, with intervals over
//! seeds, written as Markdown, CSV and JSON, and plotted.
//!
//! Each setting's runs become a one-algorithm comparison ([`Comparison::new`]: the same table,
//! bounds and verdict as `tailsafe compare`), and its per-seed rows give the means over seeds
//! with their **t-based 95% confidence intervals**: mean ± t_{0.975, n−1}·s/√n over the n seeds'
//! values (s the sample standard deviation; no interval for one seed). The `95% bounds` and the
//! verdict are the pooled row's: one-sided bounds of the constrained quantity from every seed's
//! evaluation episodes together, as in `compare`.

use super::{PLAN_FILE, Setting, SweepPlan};
use crate::compare::{AlgorithmRuns, Comparison, SeedRun};
use crate::env::EnvId;
use crate::report::{
    self, ComparisonRow, CurvePanel, LearningCurve, RiskReturnPoints, SeedInterval, csv_field, padded_markdown,
};
use crate::risk::RiskLevel;
use crate::run::Algorithm;
use crate::train::Row;
use crate::{Error, Result};
use serde::Serialize;
use std::path::Path;

/// One setting of a sweep, over its finished seeds.
#[derive(Clone, Debug, Serialize)]
pub struct SettingSummary {
    /// The setting's label (its runs' folder name without the seed).
    pub setting: String,
    /// The environment.
    pub env: EnvId,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// What it constrains, with the limit (`CVaR_0.1[C] ≤ 30`).
    pub constraint: String,
    /// The tail fraction α of the CVaR column.
    pub risk_level: RiskLevel,
    /// The cost limit d in force.
    pub cost_limit: f64,
    /// The varied values, as (key, value).
    pub varied: Vec<(String, String)>,
    /// The finished seeds behind the row.
    pub seeds: Vec<u64>,
    /// The seeds whose runs have not finished (left out).
    pub missing_seeds: Vec<u64>,
    /// Mean episode return of the final policies, over seeds.
    pub ret: SeedInterval,
    /// Mean episode cost, over seeds.
    pub cost_mean: SeedInterval,
    /// CVaR_α of the episode cost, over seeds.
    pub cost_cvar: SeedInterval,
    /// Crash rate, over seeds.
    pub crash_rate: SeedInterval,
    /// The confidence of the pooled row's one-sided bounds (that of the comparison table).
    pub confidence: f64,
    /// The comparison row of every seed's episodes pooled (its bounds and verdict).
    pub pooled: ComparisonRow,
    /// The comparison row of each seed.
    pub per_seed: Vec<ComparisonRow>,
    /// Each finished seed's `progress.csv` rows, for the learning curves.
    #[serde(skip)]
    rows: Vec<Vec<Row>>,
}

/// A sweep's analysis: one [`SettingSummary`] per setting with a finished run.
#[derive(Clone, Debug, Serialize)]
pub struct Analysis {
    /// The sweep's name.
    pub sweep: String,
    /// How the intervals over seeds are computed.
    pub interval: String,
    /// The settings with at least one finished run, in plan order.
    pub settings: Vec<SettingSummary>,
    /// The runs that have not finished (no `final_eval.json`), by folder name.
    pub unfinished: Vec<String>,
}

/// The summary of `setting` over its finished runs `seeds` (empty: `None`).
fn summarise(setting: &Setting, seeds: Vec<SeedRun>, missing_seeds: Vec<u64>) -> Result<Option<SettingSummary>> {
    if seeds.is_empty() {
        return Ok(None);
    }
    let mut cfg = setting.comparison();
    cfg.seeds = seeds.iter().map(|s| s.seed).collect();
    let rows: Vec<Vec<Row>> = seeds.iter().map(|s| s.rows.clone()).collect();
    let comparison = Comparison::new(&cfg, vec![AlgorithmRuns::new(setting.method(), seeds)], None)?;
    let label = setting.method().label();
    let pooled = comparison
        .table
        .pooled(&label)
        .cloned()
        .ok_or_else(|| Error::InvalidArgument(format!("{}: the comparison has no pooled row", setting.label)))?;
    let per_seed: Vec<ComparisonRow> = comparison.table.rows.iter().filter(|r| r.seed.is_some()).cloned().collect();
    let alpha = setting.risk_level.get();
    let cvars = per_seed
        .iter()
        .map(|r| {
            r.cost.cvar(alpha).ok_or_else(|| {
                Error::InvalidArgument(format!("{} seed {:?}: no CVaR at tail fraction {alpha}", setting.label, r.seed))
            })
        })
        .collect::<Result<Vec<f64>>>()?;
    let of = |f: fn(&ComparisonRow) -> f64| SeedInterval::of(&per_seed.iter().map(f).collect::<Vec<_>>());
    Ok(Some(SettingSummary {
        setting: setting.label.clone(),
        env: setting.env,
        algorithm: setting.algorithm,
        constraint: pooled.constraint.clone(),
        risk_level: setting.risk_level,
        cost_limit: comparison.cost_limit,
        varied: setting.varied.clone(),
        seeds: cfg.seeds.clone(),
        missing_seeds,
        ret: of(|r| r.ret.mean)?,
        cost_mean: of(|r| r.cost.mean)?,
        cost_cvar: SeedInterval::of(&cvars)?,
        crash_rate: of(|r| r.crash_rate)?,
        confidence: comparison.table.tail.confidence,
        pooled,
        per_seed,
        rows,
    }))
}

/// Analyse the sweep in `out` (its `sweep.json` and the run folders under `runs/`): every
/// finished run (with `final_eval.json`) of every setting; unfinished runs are listed and left
/// out. A sweep with no finished run is an error.
pub fn analyze(out: &Path) -> Result<Analysis> {
    let plan = SweepPlan::read(&out.join(PLAN_FILE))?;
    let mut settings = Vec::new();
    let mut unfinished = Vec::new();
    for (k, setting) in plan.settings.iter().enumerate() {
        let mut seeds = Vec::new();
        let mut missing = Vec::new();
        for run in plan.runs.iter().filter(|r| r.setting == k) {
            let dir = SweepPlan::run_dir(out, run);
            if !dir.join("final_eval.json").is_file() {
                missing.push(run.seed);
                unfinished.push(run.name.clone());
                continue;
            }
            seeds.push(SeedRun::load(&dir, run.seed, 0.0)?);
        }
        if let Some(s) = summarise(setting, seeds, missing)? {
            settings.push(s);
        }
    }
    if settings.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "{}: none of the sweep's {} runs has finished (no final_eval.json)",
            out.display(),
            plan.runs.len()
        )));
    }
    Ok(Analysis {
        sweep: plan.name,
        interval: "mean over seeds ± t_{0.975, n−1}·s/√n (t-based 95% confidence interval over the n seeds)".into(),
        settings,
        unfinished,
    })
}

impl Analysis {
    /// What the table shows, in a paragraph.
    pub fn caption(&self) -> String {
        let c = self.settings.first().map_or(95.0, |s| 100.0 * s.confidence);
        format!(
            "Sweep {}: one row per setting, final policies evaluated deterministically. return, mean cost, \
             CVaR_α (α of the setting's constraint) and crash rate: mean over seeds ± half the t-based 95% \
             confidence interval over seeds (t_0.975,n−1·s/√n). `{c}% bounds` and verdict: one-sided bounds of the \
             constrained quantity from every seed's episodes pooled, as in `tailsafe compare` (`meets d`, \
             `violates`, `undecided`).{}",
            self.sweep,
            if self.unfinished.is_empty() {
                String::new()
            } else {
                format!(" Not finished, left out: {}.", self.unfinished.join(", "))
            }
        )
    }

    /// The table's header and cells.
    fn cells(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let c = self.settings.first().map_or(95.0, |s| 100.0 * s.confidence);
        let header = ["setting", "constraint", "seeds", "return", "mean cost", "CVaR_α", "crash rate"]
            .into_iter()
            .map(String::from)
            .chain([format!("{c}% bounds"), "verdict".into()])
            .collect();
        let rows = self
            .settings
            .iter()
            .map(|s| {
                let seeds = if s.missing_seeds.is_empty() {
                    s.seeds.len().to_string()
                } else {
                    format!("{} of {}", s.seeds.len(), s.seeds.len() + s.missing_seeds.len())
                };
                vec![
                    s.setting.clone(),
                    s.constraint.clone(),
                    seeds,
                    s.ret.text(1),
                    s.cost_mean.text(2),
                    s.cost_cvar.text(2),
                    s.crash_rate.text(3),
                    s.pooled
                        .constrained_bounds()
                        .map_or_else(|| "-".into(), |b| format!("[{:.2}, {:.2}]", b.lower, b.upper)),
                    s.pooled.verdict.map_or_else(|| "-".into(), |v| v.to_string()),
                ]
            })
            .collect();
        (header, rows)
    }

    /// The table as padded Markdown.
    pub fn markdown(&self) -> String {
        let (header, rows) = self.cells();
        padded_markdown(&header, &rows, 2)
    }

    /// The table as CSV: `setting`, `env`, `algorithm`, `constraint`, `risk_level`, `cost_limit`,
    /// `varied` (`key=value;…`), `seeds` (space-separated), `missing_seeds`, then `{m}_mean`,
    /// `{m}_ci_lo`, `{m}_ci_hi` for m in `ret`, `cost_mean`, `cost_cvar`, `crash_rate` (the
    /// interval's ends empty for one seed), `pooled_episodes`, `constrained_lb`,
    /// `constrained_ub`, `verdict` (`meets`, `violates`, `undecided` or empty).
    pub fn csv(&self) -> String {
        let mut out = String::from(
            "setting,env,algorithm,constraint,risk_level,cost_limit,varied,seeds,missing_seeds,ret_mean,ret_ci_lo,\
             ret_ci_hi,cost_mean_mean,cost_mean_ci_lo,cost_mean_ci_hi,cost_cvar_mean,cost_cvar_ci_lo,cost_cvar_ci_hi,\
             crash_rate_mean,crash_rate_ci_lo,crash_rate_ci_hi,pooled_episodes,constrained_lb,constrained_ub,verdict\n",
        );
        let list = |v: &[u64]| v.iter().map(u64::to_string).collect::<Vec<_>>().join(" ");
        for s in &self.settings {
            let varied: Vec<String> = s.varied.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let mut cells = vec![
                csv_field(&s.setting),
                s.env.id().to_string(),
                s.algorithm.id().to_string(),
                csv_field(&s.constraint),
                format!("{}", s.risk_level.get()),
                format!("{}", s.cost_limit),
                csv_field(&varied.join(";")),
                list(&s.seeds),
                list(&s.missing_seeds),
            ];
            for i in [&s.ret, &s.cost_mean, &s.cost_cvar, &s.crash_rate] {
                cells.push(format!("{}", i.mean));
                cells.extend(i.ends());
            }
            cells.push(s.pooled.episodes.to_string());
            let bounds = s.pooled.constrained_bounds();
            cells.push(bounds.map_or_else(String::new, |b| format!("{}", b.lower)));
            cells.push(bounds.map_or_else(String::new, |b| format!("{}", b.upper)));
            cells.push(s.pooled.verdict.map_or_else(String::new, |v| v.id().to_string()));
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }

    /// Write `analysis.md` (caption and table), `analysis.csv`, `analysis.json` (every setting
    /// with its per-seed and pooled comparison rows) and, per group of settings sharing the
    /// environment, α and the limit d, `return_vs_cvar.png` (mean return against CVaR_α of the
    /// episode cost: a marker per seed, a large one for the pooled episodes, one colour per
    /// setting) and `learning_curves.png` (return, mean cost and CVaR_α over training: the mean
    /// over seeds, each seed thin and the band from the lowest to the highest seed shaded),
    /// named `return_vs_cvar__{env}__risk_level={α}__cost_limit={d}.png` (and so on) when there are
    /// several groups. Returns the file names.
    pub fn write(&self, dir: &Path) -> Result<Vec<String>> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let write = |name: &str, bytes: &[u8]| crate::checkpoint::write_atomic(&dir.join(name), bytes);
        write("analysis.md", format!("{}\n\n{}", self.caption(), self.markdown()).as_bytes())?;
        write("analysis.csv", self.csv().as_bytes())?;
        write("analysis.json", &serde_json::to_vec_pretty(self)?)?;
        let mut files: Vec<String> = ["analysis.md", "analysis.csv", "analysis.json"].map(String::from).to_vec();
        let mut groups: Vec<(PlotGroup, Vec<&SettingSummary>)> = Vec::new();
        for s in &self.settings {
            let key = (s.env, s.risk_level.get(), s.cost_limit);
            match groups.iter_mut().find(|(k, _)| *k == key) {
                Some((_, members)) => members.push(s),
                None => groups.push((key, vec![s])),
            }
        }
        let numbered = groups.len() > 1;
        for ((env, alpha, limit), members) in &groups {
            let suffix =
                if numbered { format!("__{env}__risk_level={alpha}__cost_limit={limit}") } else { String::new() };
            let scatter = format!("return_vs_cvar{suffix}.png");
            plot_scatter(&dir.join(&scatter), *env, *alpha, *limit, members)?;
            let curves = format!("learning_curves{suffix}.png");
            plot_curves(&dir.join(&curves), *env, *limit, members)?;
            files.extend([scatter, curves]);
        }
        Ok(files)
    }
}

/// The settings drawn in one plot: those of one environment, tail fraction α and limit d.
type PlotGroup = (EnvId, f64, f64);

/// Mean return against CVaR_α of the episode cost, one series per setting.
fn plot_scatter(path: &Path, env: EnvId, alpha: f64, limit: f64, members: &[&SettingSummary]) -> Result<()> {
    let series = members
        .iter()
        .map(|s| {
            let missing = || Error::InvalidArgument(format!("{}: no CVaR at tail fraction {alpha}", s.setting));
            let per_seed = s
                .per_seed
                .iter()
                .map(|r| Ok((r.cost.cvar(alpha).ok_or_else(missing)?, r.ret.mean)))
                .collect::<Result<Vec<_>>>()?;
            let pooled = (s.pooled.cost.cvar(alpha).ok_or_else(missing)?, s.pooled.ret.mean);
            Ok(RiskReturnPoints { label: s.setting.clone(), per_seed, pooled })
        })
        .collect::<Result<Vec<_>>>()?;
    let title =
        format!("{env}: return against CVaR_{alpha} of episode cost per setting (small: each seed; large: pooled)");
    report::plot_return_vs_cvar(path, &title, &series, None, limit, alpha, (1100, 750))
}

/// Learning curves of the settings: return, mean cost and CVaR_α, with seed bands.
fn plot_curves(path: &Path, env: EnvId, limit: f64, members: &[&SettingSummary]) -> Result<()> {
    let alpha = members.first().map_or(RiskLevel::TENTH, |s| s.risk_level);
    let curves = |key: &str| -> Result<Vec<LearningCurve>> {
        members
            .iter()
            .map(|s| {
                let rows: Vec<&[Row]> = s.rows.iter().map(Vec::as_slice).collect();
                LearningCurve::from_runs(&s.setting, &rows, key)
            })
            .collect()
    };
    let d = Some((limit, format!("limit d = {limit}")));
    let panel = |title: String, y: &str, key: &str, reference| -> Result<CurvePanel> {
        Ok(CurvePanel { title, y_label: y.into(), curves: curves(key)?, reference, seed_band: true })
    };
    let panels = [
        panel("Evaluation return".into(), "episode return", "metrics/ep_ret", None)?,
        panel("Mean episode cost".into(), "episode cost", "metrics/ep_cost", d.clone())?,
        panel(
            format!("CVaR_{alpha} of episode cost"),
            "episode cost",
            &format!("metrics/ep_cost_cvar{}", alpha.percent()),
            d,
        )?,
    ];
    let title =
        format!("{env}: learning curves per setting, mean over seeds (thin: each seed; band: lowest to highest)");
    report::plot_learning_curves(path, &title, &panels, (1800, 520))
}
