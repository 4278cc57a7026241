#![cfg(feature = "training")]
//! The Gaussian safety critic learns the mean and the variance of the discounted cumulative
//! cost on a small Markov chain whose moments are known exactly, with and without terminals.
//!
//! The chain (one action, so the critic evaluates the chain itself; states one-hot):
//!
//! | state | cost | next state |
//! |---|---|---|
//! | 0 | 0 or 2, each w.p. ½ | 1 |
//! | 1 | 1 | 2 w.p. 0.7, 0 w.p. 0.3 |
//! | 2 | 0.5 w.p. 0.4, else 0 | 2 w.p. 0.8; else 0 (no terminals) or a terminal (with terminals) |
//!
//! The cost and the next state are independent given the state, so with γ the discount and P the
//! transition matrix among non-terminal states, the mean M and the second moment S of
//! C(s) = c + γ·C(s′) solve the linear systems
//! M = c̄ + γ·P·M and S = E[c²] + 2γ·c̄ ∘ (P·M) + γ²·P·S, and the variance is V = S − M².
//!
//! What the critic's losses converge to. The mean loss (MSE) converges to M. The per-sample
//! variance target V^T = c² + (1 − d)(2γc·M′ + γ²V′ + γ²M′²) − M(s)² is an unbiased but noisy
//! estimate of V(s), often negative for a single sample. With [`VarianceLoss::Mse`] the critic
//! converges to E[V^T] = V, the true variance: tested within 10%. With the reference's loss
//! ([`VarianceLoss::Wasserstein`], the default), the target is clipped to [1e-8, 1e8] and the
//! W2 distance ½(V + V^T − 2√(V·V^T)) is minimised at (E√V^T)²; the test computes that fixed
//! point exactly (iterating the expected minimiser over the chain), checks that the critic
//! converges to it (within 10% + 0.02), and records how far it is from the true variance on this chain
//! (a property of the method, not of this implementation: up to −75%).

use tailsafe::buffer::{Batch, ReplayBuffer, Transition};
use tailsafe::envs::Rng;
use tailsafe::nn::{AdamConfig, CostBatch, GaussianSafetyCritic, SafetyCriticConfig, VarianceLoss};
use tailsafe::risk::RiskMeasure;

const GAMMA: f64 = 0.9;

/// One state of the chain: (cost outcomes with probabilities, next states with probabilities;
/// `None` = terminal).
type State = (Vec<(f64, f64)>, Vec<(Option<usize>, f64)>);

/// The chain's three states.
fn chain(terminals: bool) -> Vec<State> {
    vec![
        (vec![(0.0, 0.5), (2.0, 0.5)], vec![(Some(1), 1.0)]),
        (vec![(1.0, 1.0)], vec![(Some(2), 0.7), (Some(0), 0.3)]),
        (vec![(0.5, 0.4), (0.0, 0.6)], vec![(Some(2), 0.8), (if terminals { None } else { Some(0) }, 0.2)]),
    ]
}

/// Solve A·x = b (3×3, Gaussian elimination with partial pivoting).
fn solve(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> [f64; 3] {
    for col in 0..3 {
        let p = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).expect("pivot");
        a.swap(col, p);
        b.swap(col, p);
        for row in col + 1..3 {
            let f = a[row][col] / a[col][col];
            let pivot = a[col];
            for (x, p) in a[row].iter_mut().zip(pivot).skip(col) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// The exact mean and variance of the discounted cumulative cost from each state.
fn exact_moments(terminals: bool) -> ([f64; 3], [f64; 3]) {
    let ch = chain(terminals);
    let mut p = [[0.0; 3]; 3];
    let (mut c1, mut c2) = ([0.0; 3], [0.0; 3]);
    for (s, (costs, next)) in ch.iter().enumerate() {
        c1[s] = costs.iter().map(|(c, q)| c * q).sum();
        c2[s] = costs.iter().map(|(c, q)| c * c * q).sum();
        for (n, q) in next {
            if let Some(n) = n {
                p[s][*n] += q;
            }
        }
    }
    let lhs = |g: f64| {
        let mut a = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] = f64::from(u8::from(i == j)) - g * p[i][j];
            }
        }
        a
    };
    let m = solve(lhs(GAMMA), c1);
    let pm: Vec<f64> = (0..3).map(|i| (0..3).map(|j| p[i][j] * m[j]).sum()).collect();
    let rhs = [0, 1, 2].map(|i| c2[i] + 2.0 * GAMMA * c1[i] * pm[i]);
    let s = solve(lhs(GAMMA * GAMMA), rhs);
    (m, [0, 1, 2].map(|i| s[i] - m[i] * m[i]))
}

/// The fixed point of the W2 variance loss: V(s) = (E√V^T)², with
/// V^T = c² + (1 − d)(2γc·M′ + γ²V′ + γ²M′²) − M(s)², iterated to convergence.
fn w2_fixed_point(terminals: bool, m: &[f64; 3]) -> [f64; 3] {
    let ch = chain(terminals);
    let mut v = [1.0; 3];
    for _ in 0..10_000 {
        let mut next = [0.0; 3];
        for (s, (costs, nexts)) in ch.iter().enumerate() {
            let mut root = 0.0;
            for (c, qc) in costs {
                for (n, qn) in nexts {
                    let vt = match n {
                        Some(n) => c * c + 2.0 * GAMMA * c * m[*n] + GAMMA * GAMMA * (v[*n] + m[*n] * m[*n]),
                        None => c * c,
                    } - m[s] * m[s];
                    root += qc * qn * vt.max(1e-8).sqrt();
                }
            }
            next[s] = root * root;
        }
        v = next;
    }
    v
}

fn sample(options: &[(f64, f64)], rng: &mut Rng) -> f64 {
    let u = rng.uniform();
    let mut acc = 0.0;
    for (x, q) in options {
        acc += q;
        if u < acc {
            return *x;
        }
    }
    options[options.len() - 1].0
}

fn one_hot(s: usize) -> [f32; 3] {
    let mut o = [0.0; 3];
    o[s] = 1.0;
    o
}

/// Train a critic on transitions sampled from the chain; return its (mean, variance) per state.
fn train(terminals: bool, loss: VarianceLoss, seed: u64) -> ([f64; 3], [f64; 3]) {
    let ch = chain(terminals);
    let mut rng = Rng::seed_from(seed);
    let mut buf = ReplayBuffer::new(30_000, 3, 1).expect("buffer");
    for _ in 0..30_000 {
        let s = (rng.uniform() * 3.0) as usize % 3;
        let (costs, nexts) = &ch[s];
        let c = sample(costs, &mut rng);
        let next: Vec<(f64, f64)> = nexts.iter().enumerate().map(|(i, (_, q))| (i as f64, *q)).collect();
        let k = sample(&next, &mut rng) as usize;
        let (n, terminal) = match nexts[k].0 {
            Some(n) => (n, false),
            None => (0, true),
        };
        buf.push(&Transition {
            obs: &one_hot(s),
            act: &[0.0],
            reward: 0.0,
            cost: c,
            next_obs: &one_hot(n),
            terminated: terminal,
            truncated: false,
        })
        .expect("push");
    }
    let cfg = SafetyCriticConfig {
        hidden: vec![32, 32],
        adam: AdamConfig::with_lr(1e-3),
        gamma: GAMMA,
        risk: RiskMeasure::cvar(0.1).expect("alpha"),
        variance_loss: loss,
    };
    let mut critic = GaussianSafetyCritic::new(3, 1, &cfg, &mut Rng::seed_from(seed + 1)).expect("critic");
    let mut batch = Batch::default();
    let zeros = vec![0.0f32; 256];
    for _ in 0..6_000 {
        buf.sample_into(256, &mut rng, &mut batch).expect("sample");
        let costs = CostBatch {
            obs: &batch.obs,
            act: &batch.act,
            cost: &batch.cost,
            next_obs: &batch.next_obs,
            terminated: &batch.terminated,
        };
        critic.update(&costs, &zeros).expect("update");
        critic.soft_update(0.01);
    }
    let obs: Vec<f32> = (0..3).flat_map(one_hot).collect();
    let (mean, var) = critic.moments(&obs, &[0.0; 3]).expect("moments");
    ([0, 1, 2].map(|i| f64::from(mean[i])), [0, 1, 2].map(|i| f64::from(var[i])))
}

fn check(terminals: bool) {
    let (m, v) = exact_moments(terminals);
    let w2 = w2_fixed_point(terminals, &m);
    eprintln!("terminals={terminals}: exact mean {m:.4?} var {v:.4?}; W2 fixed point {w2:.4?}");
    // The unbiased variance loss: the critic learns the exact mean and variance.
    let (qm, qv) = train(terminals, VarianceLoss::Mse, 5);
    eprintln!("terminals={terminals}: MSE critic mean {qm:.4?} var {qv:.4?}");
    for s in 0..3 {
        assert!((qm[s] - m[s]).abs() <= 0.03 * m[s], "state {s}: mean {} vs exact {}", qm[s], m[s]);
        assert!((qv[s] - v[s]).abs() <= 0.10 * v[s], "state {s}: variance {} vs exact {}", qv[s], v[s]);
    }
    // The reference's W2 loss: the critic learns the exact mean and the W2 fixed point.
    let (qm, qv) = train(terminals, VarianceLoss::Wasserstein, 5);
    eprintln!("terminals={terminals}: W2 critic mean {qm:.4?} var {qv:.4?}");
    for s in 0..3 {
        assert!((qm[s] - m[s]).abs() <= 0.03 * m[s], "state {s}: mean {} vs exact {}", qm[s], m[s]);
        // 10% plus 0.02 absolute: the small variance of state 2 with terminals (≈ 0.09) inherits
        // the ±2% error of the learned mean through the −M² term of its target.
        let tolerance = 0.10 * w2[s] + 0.02;
        assert!((qv[s] - w2[s]).abs() <= tolerance, "state {s}: variance {} vs W2 fixed point {}", qv[s], w2[s]);
    }
    // …which on this chain is far from the true variance at some state (the finding documented
    // on `VarianceLoss::Wasserstein`).
    let worst = (0..3).map(|s| (w2[s] - v[s]).abs() / v[s]).fold(0.0, f64::max);
    assert!(worst > 0.3, "the W2 fixed point is within {worst:.2} of the variance everywhere");
}

#[test]
fn safety_critic_learns_mean_and_variance_without_terminals() {
    check(false);
}

#[test]
fn safety_critic_learns_mean_and_variance_with_terminals() {
    check(true);
}

#[test]
fn the_terminal_mask_matters() {
    // The chain with terminals stores a terminal transition of state 2 with next_obs = state 0
    // (a placeholder, as a buffer does). A critic that bootstrapped through terminals (no (1 − d)
    // mask in its targets) would learn the moments of the looping chain, where state 2 returns
    // to state 0; state 2's cost-to-go is far larger there. Train the critic on the terminal
    // chain and check that it learns the terminal moments, not the looping ones.
    let (m_term, v_term) = exact_moments(true);
    let (m_loop, v_loop) = exact_moments(false);
    assert!((m_term[2] - m_loop[2]).abs() > 0.5 * m_term[2], "the chains differ: {m_term:?} vs {m_loop:?}");
    let (qm, qv) = train(true, VarianceLoss::Mse, 11);
    eprintln!("masked critic at state 2: mean {:.4} (terminal {:.4}, looping {:.4})", qm[2], m_term[2], m_loop[2]);
    assert!((qm[2] - m_term[2]).abs() <= 0.05 * m_term[2], "mean {} vs terminal chain {}", qm[2], m_term[2]);
    assert!((qm[2] - m_loop[2]).abs() > 0.4 * m_term[2], "mean {} is near the looping chain's {}", qm[2], m_loop[2]);
    assert!((qv[2] - v_term[2]).abs() < (qv[2] - v_loop[2]).abs(), "variance {} vs {v_term:?} / {v_loop:?}", qv[2]);
}
