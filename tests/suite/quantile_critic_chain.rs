#![cfg(feature = "training")]
//! The quantile safety critic learns the CVaR of the discounted cost-to-go on a crash / no-crash
//! Markov chain whose cost-to-go distribution is known exactly, where the Gaussian critic's CVaR
//! is wrong even with exact moments; and WCSAC-IQN (SAC with the quantile critic) updates
//! deterministically and resumes from a checkpoint.
//!
//! The chain (one action, so the critics evaluate the chain itself; states one-hot; γ = 0.9):
//!
//! | state | cost and next state |
//! |---|---|
//! | 0 (start) | 1, then state 1 |
//! | 1 (risky) | a crash w.p. p: cost 57 and terminal; else 0, then state 2 |
//! | 2 | 2 or 0, each w.p. ½, then terminal |
//!
//! The chain is acyclic, so the cost-to-go distribution of each state is a finite mixture,
//! enumerated exactly ([`Chain::distribution`]). With p = 0.08, from state 1: 57 w.p. 0.08, 1.8
//! w.p. 0.46, 0 w.p. 0.46, so CVaR₀.₁ = (0.08·57 + 0.02·1.8)/0.1 = 45.96, while the Gaussian of
//! the same moments, N(5.388, 15.24²), gives 5.388 + 1.755·15.24 = 32.14: for a crash of the
//! drone's cost C = 57 with p < α, pC/α against pC + k_α·C√(p(1 − p)), the Gaussian CVaR is too
//! low. Both critics learn from the same 30,000 transitions, the Gaussian one with the unbiased
//! variance loss (`VarianceLoss::Mse`, so that it learns the exact moments and its error is the
//! Gaussian shape's alone).
//!
//! Why p = 0.08 and not 0.05: the reference's fractions put few training levels τ̂ just below
//! 1 − 1/N (= 0.95 for N = 20, where the last midpoint τ̂_N = 1 − w_N/2 is mostly 0.954–0.998),
//! so a jump of the quantile function there is learnt early and the CVaR read too high: at
//! p = 0.05 the learnt CVaR of states 0 and 1 is +0.8 to +3.5 (+2.0 on average) over the exact
//! 27.5 and 29.4 on six seeds, where the Gaussian's is −3.8 and −4.2. At p = 0.08 the same seeds
//! give −1.8 to +0.3 of 42.4 and 46.0. [`too_few_fractions_lose_the_bootstrapped_crash`] shows
//! the other side of N.

use std::collections::HashMap;
use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::algos::wcsac::ConstraintConfig;
use tailsafe::buffer::{Batch, ReplayBuffer, Transition};
use tailsafe::envs::{BoxSpace, Rng};
use tailsafe::nn::{
    AdamConfig, CostBatch, GaussianSafetyCritic, QuantileCriticConfig, QuantileSafetyCritic, QuantileSettings,
    SafetyCriticConfig, VarianceLoss,
};
use tailsafe::risk::RiskMeasure;

const GAMMA: f64 = 0.9;
const CRASH: f64 = 57.0;
const ALPHA: f64 = 0.1;
const STATES: [usize; 3] = [0, 1, 2];

/// One outcome of a state: (probability, cost, next state; `None` = terminal).
type Outcome = (f64, f64, Option<usize>);

/// The chain with crash probability `p`.
struct Chain {
    states: Vec<Vec<Outcome>>,
}

impl Chain {
    fn new(p: f64) -> Self {
        Self {
            states: vec![
                vec![(1.0, 1.0, Some(1))],
                vec![(p, CRASH, None), (1.0 - p, 0.0, Some(2))],
                vec![(0.5, 2.0, None), (0.5, 0.0, None)],
            ],
        }
    }

    /// The exact distribution of C(s) = c + γ·C(s′) (C = c at a terminal) as (probability,
    /// value) pairs, by enumeration (the chain is acyclic).
    fn distribution(&self, s: usize) -> Vec<(f64, f64)> {
        self.states[s]
            .iter()
            .flat_map(|&(q, c, next)| match next {
                None => vec![(q, c)],
                Some(n) => self.distribution(n).into_iter().map(|(qn, x)| (q * qn, c + GAMMA * x)).collect(),
            })
            .collect()
    }

    /// The exact CVaR_α of every state.
    fn cvars(&self) -> Vec<f64> {
        STATES.iter().map(|s| exact_cvar(&self.distribution(*s), ALPHA)).collect()
    }

    /// 10,000 transitions of each state, its outcomes in their exact proportions (so that the
    /// data's distribution is the chain's and a critic's error is its own, not the sample's); a
    /// terminal transition stores state 0 as its placeholder next observation (a critic that
    /// bootstrapped through terminals would be far off).
    fn buffer(&self) -> ReplayBuffer {
        let per_state = 10_000;
        let mut buf = ReplayBuffer::new(3 * per_state, 3, 1).expect("buffer");
        for (s, outcomes) in self.states.iter().enumerate() {
            for &(q, cost, next) in outcomes {
                for _ in 0..(q * per_state as f64).round() as usize {
                    buf.push(&Transition {
                        obs: &one_hot(s),
                        act: &[0.0],
                        reward: 0.0,
                        cost,
                        next_obs: &one_hot(next.unwrap_or(0)),
                        terminated: next.is_none(),
                        truncated: false,
                    })
                    .expect("push");
                }
            }
        }
        buf
    }
}

/// The exact CVaR at tail fraction α: the mean of the largest α of the probability mass.
fn exact_cvar(dist: &[(f64, f64)], alpha: f64) -> f64 {
    let mut d = dist.to_vec();
    d.sort_by(|a, b| b.1.total_cmp(&a.1));
    let (mut mass, mut total) = (0.0, 0.0);
    for (q, x) in d {
        let take = q.min(alpha - mass);
        if take <= 0.0 {
            break;
        }
        mass += take;
        total += take * x;
    }
    total / alpha
}

/// Mean and variance of a distribution.
fn moments(dist: &[(f64, f64)]) -> (f64, f64) {
    let mean: f64 = dist.iter().map(|(q, x)| q * x).sum();
    (mean, dist.iter().map(|(q, x)| q * (x - mean).powi(2)).sum())
}

fn one_hot(s: usize) -> [f32; 3] {
    let mut o = [0.0; 3];
    o[s] = 1.0;
    o
}

fn obs() -> Vec<f32> {
    STATES.iter().flat_map(|s| one_hot(*s)).collect()
}

/// Train on `updates` batches of `batch_size` from `buf` (a′ = 0: one action).
fn train(
    buf: &ReplayBuffer,
    updates: usize,
    batch_size: usize,
    seed: u64,
    mut step: impl FnMut(&CostBatch<'_>, &[f32]),
) {
    let mut rng = Rng::seed_from(seed);
    let mut batch = Batch::default();
    let zeros = vec![0.0f32; batch_size];
    for _ in 0..updates {
        buf.sample_into(batch_size, &mut rng, &mut batch).expect("sample");
        let costs = CostBatch {
            obs: &batch.obs,
            act: &batch.act,
            cost: &batch.cost,
            next_obs: &batch.next_obs,
            terminated: &batch.terminated,
        };
        step(&costs, &zeros);
    }
}

/// A quantile critic of N fractions (K = 32 cosines, κ = 1: the defaults), 3,000 updates of 128
/// transitions from `buf` with Polyak 0.01: its CVaR_α and its mean (α = 1) at each state.
fn train_quantile(buf: &ReplayBuffer, quantiles: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let cfg = QuantileCriticConfig {
        hidden: vec![32, 32],
        adam: AdamConfig::with_lr(3e-3),
        gamma: GAMMA,
        risk: RiskMeasure::cvar(ALPHA).expect("alpha"),
        quantile: QuantileSettings { quantiles, ..Default::default() },
    };
    let mut critic = QuantileSafetyCritic::new(3, 1, &cfg, &mut Rng::seed_from(seed))
        .expect("critic")
        .with_threads(2)
        .expect("lanes");
    train(buf, 3_000, 128, seed + 2, |b, a| {
        critic.update(b, a).expect("update");
        critic.soft_update(0.01);
    });
    let read = |risk| -> Vec<f64> {
        critic.cvar_values_at(&obs(), &[0.0; 3], risk).expect("cvar").into_iter().map(f64::from).collect()
    };
    (read(cfg.risk), read(RiskMeasure::Expectation))
}

#[test]
fn the_quantile_critic_learns_the_crash_cvar_the_gaussian_critic_misses() {
    let chain = Chain::new(0.08);
    let buf = chain.buffer();
    let risk = RiskMeasure::cvar(ALPHA).expect("alpha");
    let k = risk.gaussian_coefficient();
    let exact = chain.cvars();
    let exact_moments: Vec<(f64, f64)> = STATES.iter().map(|s| moments(&chain.distribution(*s))).collect();
    let gaussian_of_exact: Vec<f64> = exact_moments.iter().map(|(m, v)| m + k * v.sqrt()).collect();
    eprintln!("exact CVaR_{ALPHA} {exact:.3?}; Gaussian CVaR of the exact moments {gaussian_of_exact:.3?}");

    // The quantile critic, N = 20 (the reference's).
    let (q_cvar, q_mean) = train_quantile(&buf, 20, 5);

    // The Gaussian critic with the unbiased variance loss.
    let gcfg = SafetyCriticConfig {
        hidden: vec![64, 64],
        adam: AdamConfig::with_lr(1e-3),
        gamma: GAMMA,
        risk,
        variance_loss: VarianceLoss::Mse,
    };
    let mut gaussian = GaussianSafetyCritic::new(3, 1, &gcfg, &mut Rng::seed_from(5)).expect("critic");
    train(&buf, 4_000, 256, 7, |b, a| {
        gaussian.update(b, a).expect("update");
        gaussian.soft_update(0.01);
    });
    let (g_mean, g_var) = gaussian.moments(&obs(), &[0.0; 3]).expect("moments");
    let g_mean: Vec<f64> = g_mean.into_iter().map(f64::from).collect();
    let g_cvar: Vec<f64> = g_mean.iter().zip(&g_var).map(|(m, v)| m + k * f64::from(*v).sqrt()).collect();

    for s in STATES {
        let (m, v) = exact_moments[s];
        eprintln!(
            "state {s}: CVaR_0.1 exact {:.3} | quantile {:.3} (error {:+.3}) | Gaussian {:.3} (error {:+.3}; \
             of the exact moments {:+.3}) | mean exact {m:.3}, quantile {:.3}, Gaussian {:.3} | variance exact {v:.2}, \
             Gaussian {:.2}",
            exact[s],
            q_cvar[s],
            q_cvar[s] - exact[s],
            g_cvar[s],
            g_cvar[s] - exact[s],
            gaussian_of_exact[s] - exact[s],
            q_mean[s],
            g_mean[s],
            g_var[s],
        );
    }
    for s in STATES {
        let m = exact_moments[s].0;
        // The quantile critic: CVaR within 5% + 0.3 of the exact value (2.4 of 42.4 at the start
        // state; the largest error over six seeds is 1.8), and its mean (α = 1 reads the whole
        // learnt distribution) within 5% + 0.05.
        let tolerance = 0.05 * exact[s] + 0.3;
        assert!(
            (q_cvar[s] - exact[s]).abs() <= tolerance,
            "state {s}: quantile CVaR {} vs exact {}",
            q_cvar[s],
            exact[s]
        );
        assert!((q_mean[s] - m).abs() <= 0.05 * m + 0.05, "state {s}: quantile mean {} vs exact {m}", q_mean[s]);
        // The Gaussian critic learnt the means (within 10%)…
        assert!((g_mean[s] - m).abs() <= 0.10 * m, "state {s}: Gaussian mean {} vs {m}", g_mean[s]);
    }
    // …but on the crash states its CVaR is off by more than twice the quantile critic's error
    // (on state 2, two points {0, 2}, both are off by a few tenths).
    for s in [0, 1] {
        let (q_err, g_err) = ((q_cvar[s] - exact[s]).abs(), (g_cvar[s] - exact[s]).abs());
        assert!(g_err > 2.0 * q_err, "state {s}: Gaussian error {g_err:.3} vs quantile error {q_err:.3}");
        // The Gaussian shape's own error, from the exact moments: 29–30% below the CVaR.
        assert!(exact[s] - gaussian_of_exact[s] > 0.25 * exact[s], "state {s}: {gaussian_of_exact:?} vs {exact:?}");
    }
}

#[test]
fn too_few_fractions_lose_the_bootstrapped_crash() {
    // The targets read Z′(s′, a′, τ̂′_j) at the midpoints only, the last at τ̂′_N = 1 − w_N/2,
    // ≈ 1 − 1/(2N) on average, and training reads Z at the same midpoints: quantiles above that are
    // neither backed up nor fitted. With N = 8 (≈ 0.94) the crash mass p = 0.05 of state 1 mostly
    // falls outside, so the start state, which sees the crash only through the bootstrap, loses it
    // (over six seeds: −16 to −23 of an exact 27.5). Keep N ≳ 1/(2p).
    let chain = Chain::new(0.05);
    let exact = chain.cvars();
    let (cvar, _) = train_quantile(&chain.buffer(), 8, 5);
    eprintln!("p = 0.05, N = 8: CVaR_0.1 {cvar:.3?} vs exact {exact:.3?}");
    assert!(exact[0] - cvar[0] > 10.0, "start state: CVaR {} vs exact {}", cvar[0], exact[0]);
}

fn wcsac_iqn(threads: usize) -> Sac {
    let mut constraint = ConstraintConfig::wcsac_iqn(0.1, 5.0).expect("wcsac-iqn");
    if let tailsafe::algos::wcsac::SafetyCriticKind::Quantile(q) = &mut constraint.critic {
        q.quantiles = 8;
    }
    let cfg =
        SacConfig { hidden: vec![32, 32], batch_size: 64, threads, constraint: Some(constraint), ..Default::default() };
    Sac::new(cfg, &BoxSpace::uniform(3, -1.0, 1.0), &BoxSpace::uniform(1, -1.0, 1.0), Some(100), 7).expect("sac")
}

#[test]
fn wcsac_iqn_updates_are_deterministic_and_resume_from_a_checkpoint() {
    let buf = Chain::new(0.08).buffer();
    let mut rng = Rng::seed_from(2);
    let batches: Vec<Batch> = (0..6)
        .map(|_| {
            let mut b = Batch::default();
            buf.sample_into(64, &mut rng, &mut b).expect("sample");
            b
        })
        .collect();
    let mut one = wcsac_iqn(1);
    let mut two = wcsac_iqn(2);
    for b in &batches[..3] {
        let (m1, m2) = (one.update(b).expect("1 lane"), two.update(b).expect("2 lanes"));
        assert_eq!(m1.0, m2.0, "metrics do not depend on the thread count");
        let keys: Vec<&str> = m1.0.iter().map(|(k, _)| k.as_str()).collect();
        for key in
            ["train/cost_critic_loss", "train/cost_value", "train/cost_risk", "train/cost_risk_pi", "train/lambda"]
        {
            assert!(keys.contains(&key), "{key} in {keys:?}");
        }
    }
    assert_eq!(one.flat_params(), two.flat_params());
    // The checkpoint: the quantile network, its Adam moments and its generator of fractions.
    let tensors: HashMap<_, _> = one.checkpoint_tensors().expect("tensors").into_iter().collect();
    for name in ["cost_quantile.online.0.weight", "cost_quantile.target.2.bias", "adam.cost_quantile.m"] {
        assert!(tensors.contains_key(name), "{name} is checkpointed");
    }
    assert!(!tensors.keys().any(|k| k.starts_with("cost_mean")), "no Gaussian networks");
    let state = one.state();
    assert!(state.cost_critic_rng.is_some(), "the fractions' generator is checkpointed");
    let json = serde_json::to_string(&state).expect("json");
    let state = serde_json::from_str(&json).expect("json");
    let mut resumed = Sac::from_checkpoint(
        state,
        &tensors,
        &BoxSpace::uniform(3, -1.0, 1.0),
        &BoxSpace::uniform(1, -1.0, 1.0),
        Some(100),
    )
    .expect("restore");
    assert_eq!(resumed.flat_params(), one.flat_params());
    for b in &batches[3..] {
        assert_eq!(one.update(b).expect("update").0, resumed.update(b).expect("resumed").0);
    }
    assert_eq!(one.flat_params(), resumed.flat_params(), "the resumed learner takes the same steps");
    // A checkpoint without the generator is refused, naming what is missing.
    let mut state = one.state();
    state.cost_critic_rng = None;
    let err = Sac::from_checkpoint(
        state,
        &tensors,
        &BoxSpace::uniform(3, -1.0, 1.0),
        &BoxSpace::uniform(1, -1.0, 1.0),
        Some(100),
    )
    .expect_err("no generator");
    assert!(err.to_string().contains("generator"), "{err}");
}

/// The sweep behind the numbers over six seeds in the module documentation: the quantile
/// critic's CVaR errors on the chain for seeds 1–6 (critic and batches; the data is exact).
/// `P=0.05 N=8 cargo test --test suite quantile_critic_chain::seed_sweep -- --ignored --nocapture`
/// (defaults p = 0.08, N = 20).
#[test]
#[ignore = "a sweep for the documentation (~1 min), not a check"]
fn seed_sweep() {
    let var = |name: &str| std::env::var(name).ok().and_then(|v| v.parse::<f64>().ok());
    let p = var("P").unwrap_or(0.08);
    let quantiles = var("N").map_or(20, |n| n as usize);
    let chain = Chain::new(p);
    let exact = chain.cvars();
    for seed in 1..=6 {
        let (cvar, mean) = train_quantile(&chain.buffer(), quantiles, seed);
        let errors: Vec<f64> = STATES.iter().map(|&s| cvar[s] - exact[s]).collect();
        eprintln!("p {p}, N {quantiles}, seed {seed}: CVaR errors {errors:+.3?}, means {mean:.3?}");
    }
}
