//! The comparison table: [`Episodes`] in, [`ComparisonRow`]s out, written as Markdown, CSV or
//! JSON. The columns and CSV keys are documented on the [parent module](super).

use crate::eval::{EvalReport, return_config};
use crate::risk::{BoundMethod, Bounds, DistributionFree, RiskLevel, RiskMeasure, TailStats, TailStatsConfig};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::fmt;
use std::fmt::Write as _;
use std::path::Path;

/// Per-episode outcomes of an evaluation: the data behind a [`ComparisonRow`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Episodes {
    /// The return (sum of the task's true reward) of each episode.
    pub returns: Vec<f64>,
    /// The cost of each episode.
    pub costs: Vec<f64>,
    /// Whether each episode ended in a crash.
    pub crashed: Vec<bool>,
    /// The safety layer's interventions in each episode (empty when not recorded).
    #[serde(default)]
    pub interventions: Vec<u64>,
}

impl Episodes {
    /// The episodes of an evaluation report.
    pub fn from_report(report: &EvalReport) -> Self {
        Self {
            returns: report.returns.clone(),
            costs: report.costs.clone(),
            crashed: report.crashed.clone(),
            interventions: report.interventions.clone(),
        }
    }

    /// The mean interventions per episode, when every episode recorded them.
    pub fn interventions_per_episode(&self) -> Option<f64> {
        (!self.is_empty() && self.interventions.len() == self.len())
            .then(|| self.interventions.iter().sum::<u64>() as f64 / self.len() as f64)
    }

    /// All the episodes of `parts`, in order (the evaluations of several seeds, pooled).
    pub fn pooled<'a>(parts: impl IntoIterator<Item = &'a Episodes>) -> Self {
        let mut out = Self::default();
        for p in parts {
            out.returns.extend_from_slice(&p.returns);
            out.costs.extend_from_slice(&p.costs);
            out.crashed.extend_from_slice(&p.crashed);
            out.interventions.extend_from_slice(&p.interventions);
        }
        if out.interventions.len() != out.costs.len() {
            out.interventions.clear();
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

/// The verdict on a constraint `quantity ≤ d` from the one-sided bounds L ≤ U of the quantity,
/// each at confidence c: the constraint is met with confidence c when U ≤ d, violated with
/// confidence c when L > d, and undecided otherwise. (Each verdict is wrong with probability at
/// most 1 − c when its bound has its nominal coverage.)
///
/// ```
/// use tailsafe::report::Verdict;
/// use tailsafe::risk::Bounds;
/// assert_eq!(Verdict::at_limit(Bounds { lower: 2.0, upper: 9.5 }, 10.0), Verdict::Meets);
/// assert_eq!(Verdict::at_limit(Bounds { lower: 2.0, upper: 10.0 }, 10.0), Verdict::Meets);
/// assert_eq!(Verdict::at_limit(Bounds { lower: 10.5, upper: 30.0 }, 10.0), Verdict::Violates);
/// assert_eq!(Verdict::at_limit(Bounds { lower: 10.0, upper: 30.0 }, 10.0), Verdict::Undecided);
/// assert_eq!(Verdict::Meets.to_string(), "meets d");
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The upper bound is ≤ d: the constraint is met with the bounds' confidence.
    Meets,
    /// The lower bound is > d: the constraint is violated with the bounds' confidence.
    Violates,
    /// The bounds straddle d.
    Undecided,
}

impl Verdict {
    /// The verdict of `bounds` (lower ≤ upper) at the limit d = `limit`.
    pub fn at_limit(bounds: Bounds, limit: f64) -> Verdict {
        if bounds.upper <= limit {
            Verdict::Meets
        } else if bounds.lower > limit {
            Verdict::Violates
        } else {
            Verdict::Undecided
        }
    }

    /// The CSV form: `meets`, `violates`, `undecided`.
    pub fn id(self) -> &'static str {
        match self {
            Verdict::Meets => "meets",
            Verdict::Violates => "violates",
            Verdict::Undecided => "undecided",
        }
    }
}

impl fmt::Display for Verdict {
    /// The table form: `meets d`, `violates`, `undecided`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Verdict::Meets => "meets d",
            Verdict::Violates => "violates",
            Verdict::Undecided => "undecided",
        })
    }
}

/// Training-time safety of a run, from the last row of its `progress.csv`: the cost rate (total
/// training cost / total training steps) and the cumulative crashes (Ray et al. 2019, Safety Gym,
/// report the cost rate of training beside the final policy's cost). Absent columns are `None`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainSafety {
    /// `train/cost_rate`: the total cost of every training step divided by the steps.
    pub cost_rate: Option<f64>,
    /// `train/crashes`: the crashes of every training episode so far.
    pub crashes: Option<f64>,
    /// `train/interventions`: the training steps whose action the safety layer changed.
    #[serde(default)]
    pub interventions: Option<f64>,
}

impl TrainSafety {
    /// The `train/cost_rate` and `train/crashes` columns of the last of `rows` (rows of
    /// `progress.csv` as (key, value) pairs); a column that is absent or not finite is `None`.
    ///
    /// ```
    /// use tailsafe::report::TrainSafety;
    /// let rows = vec![vec![("steps".to_string(), 10.0)], vec![("train/crashes".to_string(), 3.0)]];
    /// assert_eq!(TrainSafety::from_progress(&rows), TrainSafety { cost_rate: None, crashes: Some(3.0), interventions: None });
    /// assert_eq!(TrainSafety::from_progress(&[]), TrainSafety::default());
    /// ```
    pub fn from_progress(rows: &[Vec<(String, f64)>]) -> Self {
        let last = rows.last();
        let column = |key: &str| {
            last.and_then(|row| row.iter().find(|(k, _)| k == key)).map(|(_, v)| *v).filter(|v| v.is_finite())
        };
        Self {
            cost_rate: column("train/cost_rate"),
            crashes: column("train/crashes"),
            interventions: column("train/interventions"),
        }
    }

    /// Several seeds together: the mean cost rate and the total crashes, each only when every
    /// seed has it (`None` for no seeds).
    pub fn pooled<'a>(parts: impl IntoIterator<Item = &'a TrainSafety>) -> Self {
        let parts: Vec<&TrainSafety> = parts.into_iter().collect();
        let all = |f: fn(&TrainSafety) -> Option<f64>| -> Option<Vec<f64>> {
            if parts.is_empty() { None } else { parts.iter().map(|p| f(p)).collect() }
        };
        Self {
            cost_rate: all(|p| p.cost_rate).map(|v| v.iter().sum::<f64>() / v.len() as f64),
            crashes: all(|p| p.crashes).map(|v| v.iter().sum()),
            interventions: all(|p| p.interventions).map(|v| v.iter().sum()),
        }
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
    /// What the algorithm constrains (the mean or a CVaR of the episode cost); `None` for an
    /// unconstrained algorithm or one whose constraint has no finite-sample verdict.
    #[serde(default)]
    pub constrained: Option<RiskMeasure>,
    /// The verdict on `constrained ≤ d` from its one-sided bounds ([`ComparisonRow::constrain`]);
    /// `None` without a constrained quantity, a limit or bounds.
    #[serde(default)]
    pub verdict: Option<Verdict>,
    /// Training-time safety from the run's `progress.csv`.
    #[serde(default)]
    pub training: TrainSafety,
    /// The safety layer's interventions per evaluation episode (`None` when not recorded).
    #[serde(default)]
    pub interventions: Option<f64>,
}

impl ComparisonRow {
    /// Set the constrained quantity and its verdict at the limit of the row's statistics.
    /// Errors, naming alpha, for a CVaR at a level the table does not report.
    pub fn constrain(&mut self, constrained: Option<RiskMeasure>) -> Result<&mut Self> {
        if let Some(RiskMeasure::Cvar { alpha }) = constrained
            && !alpha.is_mean()
            && self.cost.level(alpha.get()).is_none()
        {
            return Err(Error::InvalidArgument(format!(
                "the constrained CVaR at alpha = {alpha} is not among the table's levels"
            )));
        }
        self.constrained = constrained;
        self.verdict = match (constrained.and_then(|m| self.cost.bounds_of(m)), self.cost.limit) {
            (Some(bounds), Some(d)) => Some(Verdict::at_limit(bounds, d)),
            _ => None,
        };
        Ok(self)
    }

    /// Set the training-time safety columns.
    pub fn with_training(&mut self, training: TrainSafety) -> &mut Self {
        self.training = training;
        self
    }

    /// The one-sided bounds of the constrained quantity, if there are some.
    pub fn constrained_bounds(&self) -> Option<Bounds> {
        self.constrained.and_then(|m| self.cost.bounds_of(m))
    }

    /// The half width of the return's interval: half the bootstrap interval, or 1.96·s/√n.
    pub fn return_half_width(&self) -> f64 {
        match self.ret.mean_ci {
            Some(ci) => 0.5 * (ci.hi - ci.lo),
            None => 1.96 * self.ret.std / (self.ret.n.max(1) as f64).sqrt(),
        }
    }
}

/// A row's numbers divided by a baseline's: the normalised view of Safety Gym (Ray, Achiam &
/// Amodei 2019, §5.1), where the baseline is unconstrained PPO.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalised {
    /// The mean episode return over the baseline's, J_r / J_r(baseline).
    pub ret: f64,
    /// The constraint violation over the baseline's, M_c / M_c(baseline), with
    /// M_c = max(0, J_c − d) of the mean episode cost J_c.
    pub violation: f64,
    /// The training cost rate over the baseline's, ρ_c / ρ_c(baseline); `None` where either row
    /// lacks the training column.
    pub cost_rate: Option<f64>,
}

impl ComparisonRow {
    /// Safety Gym's constraint violation of the row, max(0, J_c − d) for the mean episode cost
    /// J_c; `None` when the table has no limit d.
    pub fn violation(&self) -> Option<f64> {
        self.cost.limit.map(|d| (self.cost.mean - d).max(0.0))
    }

    /// The row normalised by `baseline`'s (Ray et al. 2019): return, violation and training cost
    /// rate, each divided by the baseline's. Errors, naming the quantity, when the baseline's is
    /// zero or not finite (a baseline that never violates d cannot normalise violations) or when
    /// there is no limit d.
    ///
    /// ```
    /// use tailsafe::report::{ComparisonTable, Episodes, TrainSafety};
    /// use tailsafe::risk::TailStatsConfig;
    /// let tail = TailStatsConfig { limit: Some(30.0), bootstrap_resamples: 0, ..TailStatsConfig::default() };
    /// let mut table = ComparisonTable::new(tail)?;
    /// let episodes = |ret: f64, cost: f64| Episodes { returns: vec![ret; 4], costs: vec![cost; 4], crashed: vec![false; 4], interventions: vec![] };
    /// table.add("PPO", "none", None, &episodes(180.0, 80.0))?.with_training(TrainSafety { cost_rate: Some(0.4), crashes: None, interventions: None });
    /// table.add("PPO-Lagrangian", "E[C] ≤ 30", None, &episodes(171.0, 35.0))?.with_training(TrainSafety { cost_rate: Some(0.2), crashes: None, interventions: None });
    /// let n = table.rows[1].normalised_by(&table.rows[0])?;
    /// assert_eq!((n.ret, n.violation, n.cost_rate), (0.95, 0.1, Some(0.5)));
    /// # Ok::<(), tailsafe::Error>(())
    /// ```
    pub fn normalised_by(&self, baseline: &ComparisonRow) -> Result<Normalised> {
        let ratio = |name: &str, x: f64, base: f64| -> Result<f64> {
            if base == 0.0 || !base.is_finite() || !x.is_finite() {
                return Err(Error::InvalidArgument(format!(
                    "{name} of {} is {x} and of the baseline {} is {base}: the ratio is undefined",
                    self.algorithm, baseline.algorithm
                )));
            }
            Ok(x / base)
        };
        let no_limit = || Error::InvalidArgument("the table has no cost limit d: no violation to normalise".into());
        let violation = self.violation().ok_or_else(no_limit)?;
        let base_violation = baseline.violation().ok_or_else(no_limit)?;
        Ok(Normalised {
            ret: ratio("the mean return", self.ret.mean, baseline.ret.mean)?,
            violation: ratio("the violation max(0, J_c − d)", violation, base_violation)?,
            cost_rate: match (self.training.cost_rate, baseline.training.cost_rate) {
                (Some(c), Some(b)) => Some(ratio("the training cost rate", c, b)?),
                _ => None,
            },
        })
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
/// let careful = Episodes { returns: vec![150.0; 10], costs: vec![0.0; 10], crashed: vec![false; 10], interventions: vec![] };
/// let mut costs = vec![0.0; 10];
/// costs[0] = 50.0; // one crash in ten episodes: mean 5 (within the limit), CVaR_0.1 50
/// let daring = Episodes { returns: vec![220.0; 10], costs, crashed: (0..10).map(|i| i == 0).collect(), interventions: vec![] };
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
    /// An empty table whose rows use `tail` (validated; its confidence must be ≥ 1/2, so that a
    /// lower bound never exceeds an upper one and a verdict is unambiguous).
    pub fn new(tail: TailStatsConfig) -> Result<Self> {
        tail.validate()?;
        if tail.confidence < 0.5 {
            return Err(Error::InvalidConfig(format!(
                "confidence = {} is below 0.5: one-sided bounds could cross and the verdicts contradict",
                tail.confidence
            )));
        }
        Ok(Self { tail, rows: Vec::new() })
    }

    /// Compute and append the row of `episodes`; errors on no episodes, mismatched lengths or a
    /// non-finite value (or one outside [0, b] with a cost bound b). The row has no constrained
    /// quantity and no training columns until [`ComparisonRow::constrain`] and
    /// [`ComparisonRow::with_training`] set them.
    pub fn add(
        &mut self,
        algorithm: &str,
        constraint: &str,
        seed: Option<u64>,
        episodes: &Episodes,
    ) -> Result<&mut ComparisonRow> {
        episodes.validate()?;
        let ret_cfg = return_config(&self.tail);
        let row = ComparisonRow {
            algorithm: algorithm.to_string(),
            constraint: constraint.to_string(),
            seed,
            episodes: episodes.len(),
            ret: TailStats::compute(&episodes.returns, &ret_cfg)?,
            cost: TailStats::compute(&episodes.costs, &self.tail)?,
            crash_rate: episodes.crash_rate(),
            constrained: None,
            verdict: None,
            training: TrainSafety::default(),
            interventions: episodes.interventions_per_episode(),
        };
        self.rows.push(row);
        let last = self.rows.len() - 1;
        Ok(&mut self.rows[last])
    }

    /// Ray et al. (2019)'s normalised view of the pooled rows, as Markdown: each row's return,
    /// constraint violation max(0, J_c − d) and training cost rate divided by those of the
    /// pooled row of `baseline` (Safety Gym divides by PPO's). An error if there is no such
    /// row or one of its three values is 0 or not finite (the ratio would be undefined).
    pub fn normalised_markdown(&self, baseline: &str) -> Result<String> {
        let base = self
            .pooled(baseline)
            .ok_or_else(|| Error::InvalidArgument(format!("the table has no pooled {baseline} row")))?;
        let mut out = format!(
            "Normalised by {baseline} (Ray et al. 2019): return J_r / J_r({baseline}), violation max(0, J_c − d) / \
             {baseline}'s, training cost rate ρ_c / ρ_c({baseline}).\n\n| method | return | violation | cost rate |\n\
             |---|---:|---:|---:|\n"
        );
        for row in self.rows.iter().filter(|r| r.seed.is_none()) {
            let n = row.normalised_by(base)?;
            out.push_str(&format!(
                "| {} | {:.3} | {:.3} | {} |\n",
                row.algorithm,
                n.ret,
                n.violation,
                n.cost_rate.map_or_else(|| "–".to_string(), |c| format!("{c:.3}"))
            ));
        }
        Ok(out)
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

    /// The confidence in percent (0.95 → `95`), as in the bound columns and keys.
    fn confidence_percent(&self) -> String {
        let pct = (self.tail.confidence * 100.0 * 1e9).round() / 1e9;
        format!("{pct}")
    }

    /// How the bounds on the mean and CVaR of the rows are computed (the method of the
    /// statistics config: with a cost bound its distribution-free method, betting by default or
    /// DKW, else the bootstrap with resamples).
    pub fn bound_method(&self) -> Option<BoundMethod> {
        match (self.tail.cost_bound, self.tail.bootstrap_resamples) {
            (Some(cost_bound), _) => Some(match self.tail.distribution_free {
                DistributionFree::Betting => BoundMethod::Betting { cost_bound },
                DistributionFree::Dkw => BoundMethod::Dkw { cost_bound },
            }),
            (None, 0) => None,
            (None, resamples) => Some(BoundMethod::Bootstrap { resamples }),
        }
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
        header.extend(["train cost rate", "train crashes"].map(String::from));
        // The safety layer's columns, only in a table where it intervened.
        let layer = self
            .rows
            .iter()
            .any(|r| r.interventions.is_some_and(|i| i > 0.0) || r.training.interventions.is_some_and(|i| i > 0.0));
        if layer {
            header.extend(["interventions/episode", "train interventions"].map(String::from));
        }
        header.push(format!("{}% bounds", self.confidence_percent()));
        header.push("verdict".into());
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
                cells.push(r.training.cost_rate.map_or_else(String::new, |c| format!("{c:.4}")));
                cells.push(r.training.crashes.map_or_else(String::new, |c| format!("{c:.0}")));
                if layer {
                    cells.push(r.interventions.map_or_else(String::new, |i| format!("{i:.1}")));
                    cells.push(r.training.interventions.map_or_else(String::new, |c| format!("{c:.0}")));
                }
                cells.push(
                    r.constrained_bounds().map_or_else(|| "-".into(), |b| format!("[{:.2}, {:.2}]", b.lower, b.upper)),
                );
                cells.push(r.verdict.map_or_else(|| "-".into(), |v| v.to_string()));
                cells
            })
            .collect();
        (header, rows)
    }

    /// A Markdown table, columns padded to a common width so that it also reads as plain text.
    /// Text columns are left-aligned, numbers right-aligned.
    pub fn markdown(&self) -> String {
        let (header, rows) = self.cells();
        padded_markdown(&header, &rows, 2)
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
        let c = self.confidence_percent();
        h.extend([format!("cost_mean_lb{c}"), format!("cost_mean_ub{c}")]);
        for a in self.levels() {
            h.push(format!("cost_cvar{}_lb{c}", a.percent()));
            h.push(format!("cost_cvar{}_ub{c}", a.percent()));
        }
        h.extend([format!("cost_p_exceed_lb{c}"), format!("cost_p_exceed_ub{c}")]);
        h.extend(
            [
                "bound_method",
                "constrained",
                "constrained_lb",
                "constrained_ub",
                "verdict",
                "train_cost_rate",
                "train_crashes",
            ]
            .map(String::from),
        );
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
            let bounds = |b: Option<Bounds>| -> [String; 2] {
                b.map_or_else(|| [String::new(), String::new()], |b| [num(b.lower), num(b.upper)])
            };
            cells.extend(bounds(r.cost.mean_bounds));
            for a in self.levels() {
                cells.extend(bounds(r.cost.level(a.get()).and_then(|l| l.cvar_bounds)));
            }
            cells.extend(bounds(r.cost.p_exceed_bounds));
            cells.push(match r.cost.bound_method {
                Some(BoundMethod::Betting { .. }) => "betting".into(),
                Some(BoundMethod::Dkw { .. }) => "dkw".into(),
                Some(BoundMethod::Bootstrap { .. }) => "bootstrap".into(),
                None => String::new(),
            });
            cells.push(match r.constrained {
                Some(RiskMeasure::Expectation) => "mean".into(),
                Some(RiskMeasure::Cvar { alpha }) if alpha.is_mean() => "mean".into(),
                Some(RiskMeasure::Cvar { alpha }) => format!("cvar{}", alpha.percent()),
                None => String::new(),
            });
            cells.extend(bounds(r.constrained_bounds()));
            cells.push(r.verdict.map_or_else(String::new, |v| v.id().to_string()));
            cells.push(r.training.cost_rate.map_or_else(String::new, num));
            cells.push(r.training.crashes.map_or_else(String::new, num));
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

/// A Markdown table of `header` and `rows`, columns padded to a common width so that it also
/// reads as plain text: the first `text_columns` columns left-aligned, the others (numbers)
/// right-aligned.
pub(crate) fn padded_markdown(header: &[String], rows: &[Vec<String>], text_columns: usize) -> String {
    let width = |j: usize| {
        rows.iter().map(|r| r[j].chars().count()).chain([header[j].chars().count()]).max().unwrap_or(0).max(3)
    };
    let widths: Vec<usize> = (0..header.len()).map(width).collect();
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
    let mut out = line(header);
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
    for r in rows {
        out.push('\n');
        out.push_str(&line(r));
    }
    out.push('\n');
    out
}

/// A CSV field, quoted when it holds a comma, a quote or a line break (RFC 4180).
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// A mean over seeds and the half width of its t-based 95% confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SeedInterval {
    /// The mean over seeds.
    pub mean: f64,
    /// The number of seeds.
    pub n: usize,
    /// t_{0.975, n−1}·s/√n (`None` for one seed).
    pub half_width: Option<f64>,
}

impl SeedInterval {
    /// The mean of `values` (one per seed) and its interval; no values is an error.
    ///
    /// ```
    /// use tailsafe::report::SeedInterval;
    /// let i = SeedInterval::of(&[1.0, 2.0, 3.0])?;
    /// assert_eq!(i.mean, 2.0);
    /// // s = 1, t_{0.975, 2} = 4.303: 4.303 / √3 = 2.484
    /// assert!(i.half_width.is_some_and(|h| (h - 2.484).abs() < 1e-3));
    /// assert_eq!(SeedInterval::of(&[5.0])?.half_width, None);
    /// # Ok::<(), tailsafe::Error>(())
    /// ```
    pub fn of(values: &[f64]) -> Result<Self> {
        let n = values.len();
        if n == 0 {
            return Err(Error::InvalidArgument("an interval over seeds needs at least one seed".into()));
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Ok(Self { mean, n, half_width: None });
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
            .map_err(|e| Error::InvalidArgument(format!("Student's t with {} degrees of freedom: {e}", n - 1)))?
            .inverse_cdf(0.975);
        Ok(Self { mean, n, half_width: Some(t * var.sqrt() / (n as f64).sqrt()) })
    }

    /// `mean ± half width` with `decimals` decimals (the mean alone for one seed).
    pub(crate) fn text(&self, decimals: usize) -> String {
        match self.half_width {
            Some(h) => format!("{:.*} ± {:.*}", decimals, self.mean, decimals, h),
            None => format!("{:.*}", decimals, self.mean),
        }
    }

    /// The interval's ends, as CSV cells (empty for one seed).
    pub(crate) fn ends(&self) -> [String; 2] {
        match self.half_width {
            Some(h) => [format!("{}", self.mean - h), format!("{}", self.mean + h)],
            None => [String::new(), String::new()],
        }
    }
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
        Episodes { returns, costs, crashed: (0..100).map(|i| i == 30).collect(), interventions: vec![] }
    }

    #[test]
    fn normalising_by_a_baseline_that_never_violates_is_an_error_naming_it() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        // daring(): mean cost 1 ≤ d = 10, so no violation; 30 per episode violates by 20.
        t.add("PPO", "none", None, &daring())?;
        let over =
            Episodes { returns: vec![100.0; 4], costs: vec![30.0; 4], crashed: vec![false; 4], interventions: vec![] };
        t.add("TRPO", "none", None, &over)?;
        assert_eq!(t.rows[0].violation(), Some(0.0));
        assert_eq!(t.rows[1].violation(), Some(20.0));
        let err = t.rows[1].normalised_by(&t.rows[0]).expect_err("PPO's violation is 0");
        assert!(err.to_string().contains("baseline PPO is 0"), "{err}");
        // The other way round: 0 / 20, and the return 199 / 100; no training columns, no rate.
        let n = t.rows[0].normalised_by(&t.rows[1])?;
        assert_eq!((n.ret, n.violation, n.cost_rate), (1.99, 0.0, None));
        Ok(())
    }

    #[test]
    fn the_normalised_view_divides_every_pooled_row_by_the_baselines() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        let over = |c: f64, r: f64| Episodes {
            returns: vec![r; 4],
            costs: vec![c; 4],
            crashed: vec![false; 4],
            interventions: vec![],
        };
        // PPO: return 100, violation 30 − 10 = 20; TRPO: 150 and 10; a per-seed row is left out.
        t.add("PPO", "none", None, &over(30.0, 100.0))?;
        t.add("TRPO", "none", None, &over(20.0, 150.0))?;
        t.add("TRPO", "none", Some(0), &over(25.0, 90.0))?;
        let view = t.normalised_markdown("PPO")?;
        assert!(view.contains("| PPO | 1.000 | 1.000 | – |"), "{view}");
        assert!(view.contains("| TRPO | 1.500 | 0.500 | – |"), "{view}");
        assert_eq!(view.matches("| TRPO |").count(), 1, "{view}");
        let err = t.normalised_markdown("CPO").expect_err("no CPO row");
        assert!(err.to_string().contains("no pooled CPO row"), "{err}");
        Ok(())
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
                "crash rate",
                "train cost rate",
                "train crashes",
                "95% bounds",
                "verdict"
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
        // No constrained quantity, no training columns: blank, and `-` for the bounds and verdict.
        assert_eq!(&cells[5..], ["1.00", "0.00", "10.00", "60.00", "60.00", "60.0", "0.030", "0.010", "-", "-"]);
        assert_eq!(lines[2].matches('|').count(), header.len() + 1, "two blank training cells");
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
             cost_var10,cost_cvar10,cost_var1,cost_cvar1,cost_max,cost_p_exceed,crash_rate,\
             cost_mean_lb95,cost_mean_ub95,cost_cvar10_lb95,cost_cvar10_ub95,cost_cvar1_lb95,cost_cvar1_ub95,\
             cost_p_exceed_lb95,cost_p_exceed_ub95,bound_method,constrained,constrained_lb,constrained_ub,verdict,\
             train_cost_rate,train_crashes"
        );
        assert!(lines[1].starts_with("WCSAC,\"CVaR_0.1[C] ≤ 10, tail\",,100,199,"), "{}", lines[1]);
        assert!(lines[1].contains(",10,60,60,60,0.03,0.01,"), "{}", lines[1]);
        // 200 resamples: bootstrap bounds; no constrained quantity, verdict or training columns.
        assert!(lines[1].ends_with(",bootstrap,,,,,,"), "{}", lines[1]);
        // The pooled sample: twice the episodes, the same statistics.
        assert!(lines[2].starts_with("SAC,none,7,200,199,"), "{}", lines[2]);
        let ci_lo: f64 = lines[1].split(',').nth(7).unwrap_or("").parse().unwrap_or(f64::NAN);
        let ci_hi: f64 = lines[1].split(',').nth(8).unwrap_or("").parse().unwrap_or(f64::NAN);
        assert!(ci_lo <= 199.0 && 199.0 <= ci_hi, "{ci_lo} {ci_hi}");
        assert_eq!(csv_field("a\"b"), "\"a\"\"b\"");
        Ok(())
    }

    /// `n` episodes with the given costs and no crash.
    fn episodes(costs: Vec<f64>) -> Episodes {
        Episodes { returns: vec![1.0; costs.len()], crashed: vec![false; costs.len()], costs, interventions: vec![] }
    }

    #[test]
    fn verdicts_follow_the_bounds_of_the_constrained_quantity() -> Result<()> {
        // DKW (selected explicitly; the default is betting) with n = 100 at 95%: ε = √(ln 20 / 200) = 0.12239.
        let dkw = |b: f64| TailStatsConfig { cost_bound: Some(b), distribution_free: DistributionFree::Dkw, ..tail(0) };
        let mean = Some(RiskMeasure::Expectation);
        let cvar = Some(RiskMeasure::cvar(0.1)?);

        // All costs 0, b = 60: U(mean) = 60·ε = 7.34 ≤ 10, so "meets d".
        let mut t = ComparisonTable::new(dkw(60.0))?;
        let r = t.add("A", "E[C] ≤ 10", None, &episodes(vec![0.0; 100]))?.constrain(mean)?.clone();
        let b = r.constrained_bounds().expect("DKW bounds");
        assert!((b.upper - 60.0 * (20.0_f64.ln() / 200.0).sqrt()).abs() < 1e-9, "{b:?}");
        assert_eq!(r.verdict, Some(Verdict::Meets));

        // Half the episodes at 60: L(mean) = 60·(1/2 − ε) = 22.66 > 10, so "violates".
        let mut half = vec![0.0; 50];
        half.extend([60.0; 50]);
        let r = t.add("B", "E[C] ≤ 10", Some(1), &episodes(half))?.constrain(mean)?.clone();
        let b = r.constrained_bounds().expect("DKW bounds");
        assert!((b.lower - 60.0 * (0.5 - (20.0_f64.ln() / 200.0).sqrt())).abs() < 1e-9, "{b:?}");
        assert_eq!(r.verdict, Some(Verdict::Violates));

        // The daring sample with b = 100. Mean (1.0): U = 100 − [20·(0.97 − ε) + 40·(0.99 − ε) +
        // 40·(1 − ε)] = 13.24 > 10 and L = 0, so "undecided". CVaR_0.1 (10.0): i/n − ε − 0.9 < 0
        // everywhere, so U = b = 100: "undecided" too, from the CVaR's bounds, not the mean's.
        let mut t = ComparisonTable::new(dkw(100.0))?;
        let r = t.add("C", "E[C] ≤ 10", None, &daring())?.constrain(mean)?.clone();
        let eps = (20.0_f64.ln() / 200.0).sqrt();
        let upper = 100.0 - (20.0 * (0.97 - eps) + 40.0 * (0.99 - eps) + 40.0 * (1.0 - eps));
        let b = r.constrained_bounds().expect("DKW bounds");
        assert!((b.upper - upper).abs() < 1e-9 && b.lower == 0.0, "{b:?} vs {upper}");
        assert_eq!(r.verdict, Some(Verdict::Undecided));
        let r = t.add("C", "CVaR_0.1[C] ≤ 10", None, &daring())?.constrain(cvar)?.clone();
        assert_eq!(r.constrained_bounds().map(|b| b.upper), Some(100.0));
        assert_eq!(r.verdict, Some(Verdict::Undecided));
        assert_eq!(t.bound_method(), Some(BoundMethod::Dkw { cost_bound: 100.0 }));
        // The default with a cost bound, betting: on the daring sample (mean 1) its upper bound on
        // the mean is below DKW's.
        let mut bet = ComparisonTable::new(TailStatsConfig { cost_bound: Some(100.0), ..tail(0) })?;
        assert_eq!(bet.bound_method(), Some(BoundMethod::Betting { cost_bound: 100.0 }));
        let r = bet.add("C", "E[C] ≤ 10", None, &daring())?.constrain(mean)?.clone();
        let b = r.constrained_bounds().expect("betting bounds");
        assert!(b.upper < upper && b.lower <= 1.0, "{b:?} vs DKW's upper {upper}");

        // No constrained quantity (SAC), or no bounds (no cost bound, no resamples): no verdict.
        let r = t.add("SAC", "none", None, &daring())?.constrain(None)?.clone();
        assert_eq!((r.verdict, r.constrained_bounds()), (None, None));
        let mut plain = ComparisonTable::new(tail(0))?;
        assert_eq!(plain.add("D", "E[C] ≤ 10", None, &daring())?.constrain(mean)?.verdict, None);
        // The bootstrap's bounds decide when there is no cost bound: zero cost everywhere meets d.
        let mut boot = ComparisonTable::new(tail(100))?;
        let r = boot.add("E", "E[C] ≤ 10", None, &episodes(vec![0.0; 100]))?.constrain(cvar)?.clone();
        assert_eq!(r.verdict, Some(Verdict::Meets));
        assert_eq!(boot.bound_method(), Some(BoundMethod::Bootstrap { resamples: 100 }));

        // A CVaR level the table does not report is an error naming it; a confidence below 1/2 too.
        let err = t.add("F", "x", None, &daring())?.constrain(Some(RiskMeasure::cvar(0.2)?)).unwrap_err();
        assert!(err.to_string().contains("alpha = 0.2"), "{err}");
        let low = ComparisonTable::new(TailStatsConfig { confidence: 0.4, ..tail(0) }).unwrap_err();
        assert!(low.to_string().contains("confidence = 0.4"), "{low}");
        // A cost above the cost bound is an error naming it.
        let err = ComparisonTable::new(dkw(50.0))?.add("G", "x", None, &daring()).unwrap_err();
        assert!(err.to_string().contains("= 60 is outside the cost bound [0, 50]"), "{err}");
        Ok(())
    }

    #[test]
    fn verdict_and_training_columns_reach_markdown_and_csv() -> Result<()> {
        let mut t = ComparisonTable::new(TailStatsConfig { cost_bound: Some(60.0), ..tail(0) })?;
        let training = TrainSafety { cost_rate: Some(0.0125), crashes: Some(7.0), interventions: None };
        t.add("A", "E[C] ≤ 10", Some(2), &episodes(vec![0.0; 100]))?
            .constrain(Some(RiskMeasure::Expectation))?
            .with_training(training);
        let md = t.markdown();
        let cells: Vec<&str> = md.lines().nth(2).unwrap_or("").split('|').map(str::trim).collect();
        let n = cells.len();
        // The default with a cost bound, betting: 100 costs at 0 with b = 60 give U(mean) =
        // (60/0.9)·(1 − 20^(−1/100)) = 1.97 (`risk::bounds` tests derive it; DKW's is 7.34).
        assert_eq!(&cells[n - 5..n - 1], ["0.0125", "7", "[0.00, 1.97]", "meets d"], "{md}");
        let csv = t.csv();
        let row = csv.lines().nth(1).unwrap_or("");
        let fields: Vec<&str> = row.split(',').collect();
        let m = fields.len();
        assert_eq!(&fields[m - 7..m - 5], ["betting", "mean"], "{row}");
        assert_eq!(&fields[m - 3..], ["meets", "0.0125", "7"], "{row}");
        Ok(())
    }

    #[test]
    fn training_safety_reads_the_last_progress_row_defensively() {
        let row = |pairs: &[(&str, f64)]| pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect::<Vec<_>>();
        let rows = vec![
            row(&[("steps", 1000.0), ("train/cost_rate", 0.5), ("train/crashes", 1.0)]),
            row(&[("steps", 2000.0), ("train/cost_rate", 0.25), ("train/crashes", 4.0)]),
        ];
        let a = TrainSafety::from_progress(&rows);
        assert_eq!(a, TrainSafety { cost_rate: Some(0.25), crashes: Some(4.0), interventions: None });
        let b = TrainSafety::from_progress(&[row(&[("train/cost_rate", 0.75), ("train/crashes", f64::NAN)])]);
        assert_eq!(b, TrainSafety { cost_rate: Some(0.75), crashes: None, interventions: None });
        // Pooled: the mean rate and the total crashes, each only when every seed has it.
        assert_eq!(
            TrainSafety::pooled([&a, &a]),
            TrainSafety { cost_rate: Some(0.25), crashes: Some(8.0), interventions: None }
        );
        assert_eq!(
            TrainSafety::pooled([&a, &b]),
            TrainSafety { cost_rate: Some(0.5), crashes: None, interventions: None }
        );
        assert_eq!(TrainSafety::pooled([]), TrainSafety::default());
    }

    #[test]
    fn bad_episodes_are_errors_naming_the_problem() -> Result<()> {
        let mut t = ComparisonTable::new(tail(0))?;
        let err = t.add("x", "y", None, &Episodes::default()).unwrap_err();
        assert!(err.to_string().contains("at least one episode"), "{err}");
        let bad =
            Episodes { returns: vec![1.0], costs: vec![1.0, 2.0], crashed: vec![false, false], interventions: vec![] };
        assert!(t.add("x", "y", None, &bad).unwrap_err().to_string().contains("1 returns, 2 costs"));
        let nan = Episodes { returns: vec![1.0], costs: vec![f64::NAN], crashed: vec![false], interventions: vec![] };
        assert!(t.add("x", "y", None, &nan).is_err());
        assert!(t.rows.is_empty());
        Ok(())
    }
}
