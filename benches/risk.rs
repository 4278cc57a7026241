//! Criterion benches of the CVaR estimators and the tail-statistics report.
//!
//! `cargo bench -p tailsafe --bench risk`. Inputs are seeded, so runs are comparable.

use criterion::{Criterion, criterion_group, criterion_main};
use rand_distr::{Distribution, Exp, StandardNormal};
use std::hint::black_box;
use tailsafe::envs::Rng;
use tailsafe::risk::{self, GaussianCvar, TailStats, TailStatsConfig};

fn normal_samples(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng::seed_from(seed);
    (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
}

/// Empirical CVaR of 10⁵ samples at alpha = 0.1: selection (unweighted) and sort (weighted).
fn empirical(c: &mut Criterion) {
    let x = normal_samples(100_000, 1);
    let mut rng = Rng::seed_from(2);
    let w: Vec<f64> = (0..x.len()).map(|_| rng.uniform_range(0.0, 2.0)).collect();
    let mut group = c.benchmark_group("empirical_cvar_1e5");
    group.bench_function("unweighted", |b| b.iter(|| risk::tail(black_box(&x), black_box(0.1))));
    group.bench_function("weighted", |b| b.iter(|| risk::weighted_tail(black_box(&x), black_box(&w), black_box(0.1))));
    group.finish();
}

/// The Gaussian closed form per call: coefficients precomputed, and computed afresh.
fn gaussian(c: &mut Criterion) {
    let g = GaussianCvar::new(0.1).expect("valid alpha");
    let mut group = c.benchmark_group("gaussian_cvar");
    group.bench_function("cvar_precomputed", |b| b.iter(|| g.cvar(black_box(1.5), black_box(0.7))));
    group.bench_function("new_and_cvar", |b| {
        b.iter(|| GaussianCvar::new(black_box(0.1)).and_then(|g| g.cvar(black_box(1.5), black_box(0.7))))
    });
    group.finish();
}

/// `TailStats::compute` on 500 exponential episode costs (mean 10), the default report (4 levels, 1000 resamples).
fn tail_stats(c: &mut Criterion) {
    let mut rng = Rng::seed_from(3);
    let exp = Exp::new(0.1).expect("valid rate");
    let costs: Vec<f64> = (0..500).map(|_| exp.sample(&mut rng)).collect();
    let cfg = TailStatsConfig { limit: Some(25.0), bootstrap_resamples: 1000, ..TailStatsConfig::default() };
    c.bench_function("tail_stats_500_episodes_1000_resamples", |b| {
        b.iter(|| TailStats::compute(black_box(&costs), black_box(&cfg)))
    });
}

criterion_group!(benches, empirical, gaussian, tail_stats);
criterion_main!(benches);
