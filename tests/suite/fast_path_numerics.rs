#![cfg(feature = "training")]
//! The hand-written fast path against plain candle-nn autograd: the same SAC, SAC-Lagrangian and
//! WCSAC updates from the same initial weights, on the same batches with the same
//! reparameterisation noise, must give the same parameters after k updates, within a tight
//! tolerance (float32 summation order differs between the two, nothing else).

use rand_distr::{Distribution, StandardNormal};
use tailsafe::algos::sac::reference::CandleSac;
use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::algos::wcsac::ConstraintConfig;
use tailsafe::buffer::{Batch, ReplayBuffer, Transition};
use tailsafe::envs::{BoxSpace, Rng};

const OBS: usize = 3;
const ACT: usize = 2;

fn buffer(seed: u64) -> ReplayBuffer {
    let mut rng = Rng::seed_from(seed);
    let mut buf = ReplayBuffer::new(1000, OBS, ACT).expect("buffer");
    for i in 0..500 {
        let mut r = |s: f64| (rng.uniform_range(-s, s)) as f32;
        let obs = [r(1.0), r(1.0), r(3.0)];
        let next = [r(1.0), r(1.0), r(3.0)];
        let act = [r(1.0), r(1.0)];
        let (reward, cost) = (f64::from(r(2.0)), f64::from(r(1.0)).abs());
        buf.push(&Transition {
            obs: &obs,
            act: &act,
            reward,
            cost,
            next_obs: &next,
            terminated: i % 17 == 0,
            truncated: false,
        })
        .expect("push");
    }
    buf
}

fn noise(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| -> f32 { StandardNormal.sample(rng) }).collect()
}

/// Run `k` updates on both paths and return the largest absolute parameter difference per network
/// and the largest parameter magnitude.
fn compare(cfg: SacConfig, k: usize) -> Vec<(String, f32, f32)> {
    let obs_space = BoxSpace::uniform(OBS, -5.0, 5.0);
    let act_space = BoxSpace::uniform(ACT, -1.0, 1.0);
    let mut fast = Sac::new(cfg, &obs_space, &act_space, Some(100), 7).expect("sac");
    let mut slow = CandleSac::from_sac(&fast).expect("candle");
    let buf = buffer(3);
    let mut rng = Rng::seed_from(11);
    let mut batch = Batch::default();
    let n = fast.config().batch_size;
    for _ in 0..k {
        buf.sample_into(n, &mut rng, &mut batch).expect("sample");
        // The fast learner draws its noise from its own generator: replay it for the reference.
        let mut noise_rng = fast.rng().clone();
        let noise_next = noise(&mut noise_rng, n * ACT);
        let noise_cur = noise(&mut noise_rng, n * ACT);
        fast.update(&batch).expect("fast update");
        slow.update(&batch, &noise_next, &noise_cur).expect("candle update");
    }
    let a = fast.flat_params();
    let b = slow.flat_params().expect("flat");
    assert_eq!(a.iter().map(|x| &x.0).collect::<Vec<_>>(), b.iter().map(|x| &x.0).collect::<Vec<_>>());
    a.iter()
        .zip(&b)
        .map(|((name, x), (_, y))| {
            assert_eq!(x.len(), y.len(), "{name}");
            let diff = x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max);
            let scale = x.iter().map(|p| p.abs()).fold(0.0, f32::max);
            (name.clone(), diff, scale)
        })
        .collect()
}

fn small(constraint: Option<ConstraintConfig>) -> SacConfig {
    SacConfig { hidden: vec![32, 32], batch_size: 64, threads: 1, constraint, ..Default::default() }
}

fn assert_close(results: &[(String, f32, f32)], k: usize) {
    for (name, diff, scale) in results {
        // Adam moves each parameter by at most ~lr per step; a difference far below lr·k means
        // the two paths take the same steps (float32 rounding only).
        assert!(*diff < 2e-5, "{name}: max |Δθ| = {diff} after {k} updates (max |θ| = {scale})");
    }
}

#[test]
fn sac_fast_path_matches_candle_autograd() {
    let k = 25;
    let r = compare(small(None), k);
    eprintln!("{r:?}");
    assert_close(&r, k);
}

#[test]
fn sac_lagrangian_fast_path_matches_candle_autograd() {
    let k = 25;
    let r = compare(small(Some(ConstraintConfig::lagrangian(5.0))), k);
    eprintln!("{r:?}");
    assert_close(&r, k);
}

#[test]
fn wcsac_fast_path_matches_candle_autograd() {
    let k = 25;
    let r = compare(small(Some(ConstraintConfig::wcsac(0.1, 5.0).expect("cfg"))), k);
    eprintln!("{r:?}");
    assert_close(&r, k);
}

#[test]
fn wcsac_with_the_mse_variance_loss_matches_candle_autograd() {
    let k = 25;
    let mut c = ConstraintConfig::wcsac(0.1, 5.0).expect("cfg");
    c.variance_loss = tailsafe::nn::VarianceLoss::Mse;
    let r = compare(small(Some(c)), k);
    eprintln!("{r:?}");
    assert_close(&r, k);
}

#[test]
fn the_averaged_policy_follows_the_actor_by_its_polyak_step_and_acts_only_deterministically() {
    // `policy_average = τ_π`: π̄ ← (1 − τ_π)·π̄ + τ_π·π after every actor step, π̄ acting
    // deterministically; the updates themselves must not change.
    let obs_space = BoxSpace::uniform(OBS, -5.0, 5.0);
    let act_space = BoxSpace::uniform(ACT, -1.0, 1.0);
    let tau_pi = 0.1f32;
    let cfg = small(None);
    let mut plain = Sac::new(cfg.clone(), &obs_space, &act_space, Some(100), 7).expect("sac");
    let averaged_cfg = SacConfig { policy_average: Some(f64::from(tau_pi)), ..cfg.clone() };
    let mut averaged = Sac::new(averaged_cfg, &obs_space, &act_space, Some(100), 7).expect("sac");
    let mut want = plain.flat_params()[0].1.clone();
    assert_eq!(averaged.averaged_params(), Some(want.as_slice()), "π̄ starts at the initial actor");
    assert_eq!(plain.averaged_params(), None);
    let buf = buffer(3);
    let mut rng = Rng::seed_from(11);
    let mut batch = Batch::default();
    for _ in 0..10 {
        buf.sample_into(cfg.batch_size, &mut rng, &mut batch).expect("sample");
        plain.update(&batch).expect("update");
        averaged.update(&batch).expect("update");
        for (w, a) in want.iter_mut().zip(&plain.flat_params()[0].1) {
            *w = (1.0 - tau_pi) * *w + tau_pi * a;
        }
    }
    assert_eq!(averaged.flat_params(), plain.flat_params(), "averaging leaves every update as it was");
    assert_eq!(averaged.averaged_params(), Some(want.as_slice()), "π̄ is the moving average of the actor");
    assert_ne!(want, plain.flat_params()[0].1, "π̄ lags the actor");
    let obs = [0.3f32, -0.7, 1.9];
    let (mut r1, mut r2) = (Rng::seed_from(5), Rng::seed_from(5));
    assert_eq!(
        averaged.act_normalized(&obs, false, &mut r1).expect("act"),
        plain.act_normalized(&obs, false, &mut r2).expect("act"),
        "training's sampled actions are the online actor's"
    );
    let (mode, mode_plain) = (
        averaged.act_normalized(&obs, true, &mut r1).expect("act"),
        plain.act_normalized(&obs, true, &mut r2).expect("act"),
    );
    assert_ne!(mode, mode_plain, "the deterministic action is π̄'s");
    // τ_π = 1 copies the actor: the deterministic actions agree again.
    let mut copy =
        Sac::new(SacConfig { policy_average: Some(1.0), ..cfg.clone() }, &obs_space, &act_space, Some(100), 7)
            .expect("sac");
    let mut fresh = Sac::new(cfg.clone(), &obs_space, &act_space, Some(100), 7).expect("sac");
    for _ in 0..3 {
        buf.sample_into(cfg.batch_size, &mut rng, &mut batch).expect("sample");
        copy.update(&batch).expect("update");
        fresh.update(&batch).expect("update");
    }
    assert_eq!(
        copy.act_normalized(&obs, true, &mut r1).expect("act"),
        fresh.act_normalized(&obs, true, &mut r2).expect("act")
    );
    for bad in [0.0, 1.5, f64::NAN] {
        let err = SacConfig { policy_average: Some(bad), ..cfg.clone() }.validate().unwrap_err().to_string();
        assert!(err.contains(&format!("policy_average = {bad}")), "{err}");
    }
}
