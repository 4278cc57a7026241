//! Comparison reports: the table that puts algorithms side by side on the *tail* of their episode
//! cost, its CSV and JSON files, and PNG plots (learning curves, cost distributions).
//!
//! The main job (`examples/mean_vs_cvar.rs`) and the command-line tool build their output from
//! these pieces:
//!
//! | item | what |
//! |---|---|
//! | [`Episodes`] | the per-episode returns, costs and crash flags of an evaluation; pooled over seeds with [`Episodes::pooled`] |
//! | [`ComparisonRow`] | one algorithm (one seed, or all seeds pooled): return with its interval, [`TailStats`](crate::risk::TailStats) of the cost, crash rate, training-time safety, the [`Verdict`] on its constraint |
//! | [`Verdict`] | `meets d` / `violates` / `undecided` from the one-sided bounds of the constrained quantity |
//! | [`TrainSafety`] | `train/cost_rate` and `train/crashes` from the last row of a run's `progress.csv` |
//! | [`ComparisonTable`] | the rows under one [`TailStatsConfig`](crate::risk::TailStatsConfig): [`markdown`](ComparisonTable::markdown), [`csv`](ComparisonTable::csv), [`write_json`](ComparisonTable::write_json) |
//! | [`LearningCurve`] | one metric of `progress.csv` rows over the steps, mean over seeds |
//! | [`plot_learning_curves`] | panels of learning curves (e.g. return, mean cost, CVaR of cost), the limit marked |
//! | [`plot_cost_distribution`] | per-algorithm histograms of episode cost (log counts) with the limit, the mean and the CVaR marked |
//! | [`plot_cost_tail`] | the empirical survival function P(C > c) of each algorithm on a log scale |
//! | [`plot_return_vs_cvar`] | mean return against CVaR_α of episode cost: a marker per algorithm and seed ([`RiskReturnPoints`]), the pooled points larger, a reference frontier ([`ReferenceFrontier`], e.g. the scripted hover controller's) and the limit |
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
//! | `train cost rate` | training-time cost rate, `train/cost_rate` of the run's last `progress.csv` row (total training cost / total training steps); pooled row: the mean over seeds; blank when the column is absent |
//! | `train crashes` | crashes while training, `train/crashes` of the last row; pooled row: the total over seeds; blank when absent |
//! | `95% bounds` | `[L, U]`: the one-sided lower and upper 95% confidence bounds (the table's confidence) of the *constrained quantity*: CVaR_α of the episode cost for a CVaR constraint, its mean for an expected-cost constraint; `-` for an algorithm without such a constraint |
//! | `verdict` | `meets d` when U ≤ d, `violates` when L > d, else `undecided` ([`Verdict`]); `-` without bounds |
//!
//! The bounds are those of [`TailStats`](crate::risk::TailStats) (see [`crate::risk::bounds`]):
//! with a cost bound b in the table's [`TailStatsConfig`](crate::risk::TailStatsConfig) the
//! distribution-free betting bounds ([`betting_cvar`](crate::risk::bounds::betting_cvar); the DKW
//! bounds of Thomas & Learned-Miller 2019 with `distribution_free = "dkw"`), whose coverage is
//! ≥ 95% for every n; without one the one-sided percentile bootstrap, whose coverage is only
//! approximate (it undercovers rare crashes at small n). [`ComparisonTable::bound_method`] names
//! the method; the comparison's caption prints it. A pooled row's bounds are bounds on the
//! quantity for a policy drawn at random among the seeds (the mixture); its episodes are a
//! stratified sample of that mixture, for which the betting upper bound and the Chernoff half of
//! the lower bound are proven as they are for i.i.d. episodes ([`crate::risk::bounds`], "Pooled
//! (stratified) samples").
//!
//! The CSV has the same rows with machine-readable keys and full precision: `algorithm`,
//! `constraint`, `seed` (empty for the pooled row), `episodes`, `ret_mean`, `ret_std`,
//! `ret_ci_lo`, `ret_ci_hi`, `cost_mean`, `cost_std`, then `cost_var{pct}` and `cost_cvar{pct}`
//! per level (`pct` as in [`RiskLevel::percent`](crate::risk::RiskLevel::percent): 0.1 → `10`), `cost_max`, `cost_p_exceed`,
//! `crash_rate`, then the bounds `cost_mean_lb{c}`, `cost_mean_ub{c}`, `cost_cvar{pct}_lb{c}` and
//! `cost_cvar{pct}_ub{c}` per level, `cost_p_exceed_lb{c}`, `cost_p_exceed_ub{c}` (`c` the
//! confidence in percent: `95`; P(C > d) by Clopper–Pearson), `bound_method` (`betting`, `dkw`,
//! `bootstrap` or empty), `constrained` (`mean`, `cvar{pct}` or empty), `constrained_lb`, `constrained_ub`,
//! `verdict` (`meets`, `violates`, `undecided` or empty), `train_cost_rate`, `train_crashes`
//! (empty when absent).
//!
//! ## Fonts
//! The plots draw text with plotters' `ab_glyph` backend and the DejaVu Sans font bundled in
//! `assets/fonts/` (Bitstream Vera licence, see `assets/fonts/LICENSE`), registered on first use:
//! no system font, fontconfig or freetype is needed.
//!
//! ## Layout
//! Two private submodules hold the code: `tables` (the comparison table and its Markdown, CSV and
//! JSON forms, and [`SeedInterval`], the t-interval of a mean over seeds) and `plots` (the
//! plotters PNG code). Every item is re-exported here, so `tailsafe::report::X` is the one public
//! path (`tailsafe::sweep` re-exports [`SeedInterval`] too, where it was first).

mod plots;
mod tables;

pub use plots::{
    CostSample, CurvePanel, LearningCurve, ReferenceFrontier, RiskReturnPoints, plot_by_parameter,
    plot_cost_distribution, plot_cost_tail, plot_learning_curves, plot_return_vs_cvar, series_color,
};
pub use tables::{ComparisonRow, ComparisonTable, Episodes, Normalised, SeedInterval, TrainSafety, Verdict};
pub(crate) use tables::{csv_field, padded_markdown};
