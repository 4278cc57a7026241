//! The safety layer's linear constraint model: for each constraint signal i, a network that maps
//! the observation to the signal's action gradient w_i(s) (and, with `drift`, its passive change
//! f_i(s)), so that the signal's value `horizon` steps later is predicted as
//!
//! ```text
//! ĉ_i(s, a) = c_i(s) + f_i(s) + w_i(s)ᵀa        (Dalal et al. 2018, eq. 2: f_i ≡ 0)
//! ```
//!
//! where c_i(s) is the signal's measured value now. It is pretrained once, before the learner
//! starts, on transitions of uniformly random actions (the paper's "single-step transitions
//! with random actions"): `samples` of them from episodes of the environment's own reset
//! distribution, `held_out` of which are kept back to measure the fit.
//!
//! The loss is the paper's, the mean squared error of the predicted next value, written on the
//! change Δ_i = c_i(s′) − c_i(s) and divided by Δ_i's standard deviation on the training part
//! (so that the drone's millimetre changes and the pendulum's radians train alike):
//! L_i = mean((Δ_i − f_i(s) − w_i(s)ᵀa)²)/σ_i². Adam, `epochs` passes of shuffled minibatches.
//!
//! With `horizon = k > 1` the random action is held for k steps and the target is the value k
//! steps later (the episode's last value when it ends sooner): an extension of the paper for
//! systems, like the 50 Hz drone, whose one-step response to the action is tiny next to the
//! passive motion. `drift` adds f_i(s), which the paper's model leaves out: the drone's altitude
//! changes by ż·Δt whatever the action.

use crate::envs::{Rng, SafeEnv};
use crate::nn::{Activation, Adam, AdamConfig, Mlp, MlpSpec, Tape, check_hidden};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// How the linear constraint model is built and pretrained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Random-action transitions collected for pretraining (training and held-out together).
    /// Ours: 20 000 (the paper does not state its dataset size).
    pub samples: usize,
    /// Fraction of the transitions held out to measure the fit (R²). Default 0.2.
    pub held_out: f64,
    /// Hidden widths of each signal's network (ReLU). Default [32, 32].
    pub hidden: Vec<usize>,
    /// Passes over the training transitions. Default 30.
    pub epochs: usize,
    /// Transitions per Adam step. Default 256.
    pub batch_size: usize,
    /// Adam's learning rate. Default 1e-3.
    pub lr: f64,
    /// k: the model predicts the signal k steps ahead, the action held (1: the paper's model).
    pub horizon: usize,
    /// Learn the passive change f_i(s) as well (false: the paper's c_i(s) + w_i(s)ᵀa).
    pub drift: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            samples: 20_000,
            held_out: 0.2,
            hidden: vec![32, 32],
            epochs: 30,
            batch_size: 256,
            lr: 1e-3,
            horizon: 1,
            drift: false,
        }
    }
}

impl ModelConfig {
    /// Check every field; errors name it.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, value: String, rule: &str| {
            Err(Error::InvalidConfig(format!("safety_layer.model.{field} = {value}: {rule}")))
        };
        if self.samples < 10 {
            return bad("samples", self.samples.to_string(), "must be at least 10");
        }
        if !(self.held_out.is_finite() && self.held_out > 0.0 && self.held_out < 1.0) {
            return bad("held_out", self.held_out.to_string(), "must be in (0, 1)");
        }
        check_hidden("safety_layer.model.hidden", &self.hidden)?;
        if self.epochs == 0 {
            return bad("epochs", "0".into(), "must be at least 1");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "must be at least 1");
        }
        AdamConfig::with_lr(self.lr).validate("safety_layer.model.lr")?;
        if self.horizon == 0 || self.horizon > 1000 {
            return bad("horizon", self.horizon.to_string(), "must be in 1..=1000 steps");
        }
        Ok(())
    }
}

/// How well one signal's model fits its held-out transitions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SignalFit {
    /// The signal's name.
    pub signal: String,
    /// Training transitions.
    pub train_samples: usize,
    /// Held-out transitions.
    pub held_out_samples: usize,
    /// The normalised loss L_i on the training transitions after the last epoch.
    pub train_loss: f64,
    /// The same loss on the held-out transitions.
    pub held_out_loss: f64,
    /// Held-out R² of the predicted change Δ_i (what the network has to learn: 0 is no better
    /// than the mean change, 1 is exact).
    pub r2_change: f64,
    /// Held-out R² of the predicted value c_i(s′) itself (high even for a poor network, since
    /// c_i(s) carries most of it).
    pub r2_next: f64,
}

/// The pretrained linear model of every constraint signal (see the module documentation).
#[derive(Clone, Debug)]
pub struct ConstraintModel {
    nets: Vec<Mlp>,
    scales: Vec<f64>,
    obs_dim: usize,
    act_dim: usize,
    drift: bool,
    fit: Vec<SignalFit>,
}

/// One random-action transition: (s, a, c(s), c(s′)).
struct Sample {
    obs: Vec<f32>,
    action: Vec<f32>,
    now: Vec<f64>,
    next: Vec<f64>,
}

impl ConstraintModel {
    /// Collect `cfg.samples` random-action transitions from `env` and fit one network per
    /// constraint signal. Deterministic given `seed` (the episodes' seeds and the actions come
    /// from it). Errors when the environment has no constraint signals or an unbounded action box.
    pub fn pretrain(env: &mut dyn SafeEnv, cfg: &ModelConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let names: Vec<String> = env.constraint_signals().iter().map(|s| s.name.to_string()).collect();
        if names.is_empty() {
            return Err(Error::InvalidConfig(format!(
                "the safety layer needs constraint signals, and {} exposes none",
                env.name()
            )));
        }
        let space = env.action_space().clone();
        if let Some(i) = (0..space.dim()).find(|&i| !(space.low[i].is_finite() && space.high[i].is_finite())) {
            return Err(Error::InvalidConfig(format!(
                "the safety layer samples random actions from the action box, and its dimension {i} is unbounded"
            )));
        }
        let (obs_dim, act_dim) = (env.observation_space().dim(), space.dim());
        let mut rng = Rng::seed_from(seed);
        let samples = collect(env, cfg, &mut rng, names.len())?;
        // A seeded shuffle, then the last `held_out` share is kept back.
        let mut order: Vec<usize> = (0..samples.len()).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let n_held = ((samples.len() as f64 * cfg.held_out).round() as usize).clamp(1, samples.len() - 1);
        let (train, held) = order.split_at(samples.len() - n_held);
        let outputs = act_dim + usize::from(cfg.drift);
        let spec = MlpSpec::new(obs_dim, &cfg.hidden, outputs, Activation::Relu)?;
        let mut nets = Vec::new();
        let mut scales = Vec::new();
        let mut fit = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let change = |s: &Sample| s.next[i] - s.now[i];
            let mean = train.iter().map(|&k| change(&samples[k])).sum::<f64>() / train.len() as f64;
            let var = train.iter().map(|&k| (change(&samples[k]) - mean).powi(2)).sum::<f64>() / train.len() as f64;
            let scale = var.sqrt().max(1e-12);
            let mut net = Mlp::new(spec.clone(), &mut rng);
            let train_loss = fit_signal(&mut net, &samples, train, i, scale, cfg, &mut rng)?;
            let model = SignalModel { net: &net, scale, act_dim, drift: cfg.drift };
            fit.push(model.score(name, &samples, train.len(), held, i, train_loss));
            nets.push(net);
            scales.push(scale);
        }
        Ok(Self { nets, scales, obs_dim, act_dim, drift: cfg.drift, fit })
    }

    /// The held-out fit of each signal's model.
    pub fn fit(&self) -> &[SignalFit] {
        &self.fit
    }

    /// The number of signals modelled.
    pub fn signals(&self) -> usize {
        self.nets.len()
    }

    /// Observation and action widths.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }

    /// For every signal, its action gradient w_i(s) and its predicted value at a = 0,
    /// c_i(s) + f_i(s), at observation `obs` with measured values `values`.
    ///
    /// # Shapes
    /// `obs`: `[obs_dim]`; `values`: `[signals]`; each gradient `[act_dim]`.
    pub fn linearise(&self, obs: &[f32], values: &[f64], tape: &mut Tape) -> Result<Vec<(Vec<f64>, f64)>> {
        if obs.len() != self.obs_dim || values.len() != self.nets.len() {
            return Err(Error::Shape(format!(
                "safety layer model: observation of length {} and {} signal values, expected {} and {}",
                obs.len(),
                values.len(),
                self.obs_dim,
                self.nets.len()
            )));
        }
        let mut out = Vec::with_capacity(self.nets.len());
        for (i, (net, scale)) in self.nets.iter().zip(&self.scales).enumerate() {
            let u = net.forward(obs, 1, tape);
            let w: Vec<f64> = u[..self.act_dim].iter().map(|v| f64::from(*v) * scale).collect();
            let f = if self.drift { f64::from(u[self.act_dim]) * scale } else { 0.0 };
            if !(f.is_finite() && w.iter().all(|v| v.is_finite()) && values[i].is_finite()) {
                return Err(Error::NonFinite {
                    step: None,
                    what: format!("safety layer model of signal {i}: gradient {w:?}, drift {f}, value {}", values[i]),
                });
            }
            out.push((w, values[i] + f));
        }
        Ok(out)
    }
}

/// Random-action transitions from `env` (see the module documentation).
fn collect(env: &mut dyn SafeEnv, cfg: &ModelConfig, rng: &mut Rng, signals: usize) -> Result<Vec<Sample>> {
    let space = env.action_space().clone();
    let mut samples = Vec::with_capacity(cfg.samples);
    let mut obs = env.reset(Some(rng.next_u64()));
    let mut now = env.constraint_values();
    while samples.len() < cfg.samples {
        let action: Vec<f32> = (0..space.dim())
            .map(|j| rng.uniform_range(f64::from(space.low[j]), f64::from(space.high[j])) as f32)
            .collect();
        let mut next = now.clone();
        let mut after = obs.clone();
        let mut done = false;
        for _ in 0..cfg.horizon {
            let step = env.step(&action)?;
            next = step.info.constraint_values;
            after = step.obs;
            if step.terminated || step.truncated {
                done = true;
                break;
            }
        }
        if next.len() != signals || now.len() != signals {
            return Err(Error::Shape(format!(
                "{} reported {} and {} constraint values for {signals} signals",
                env.name(),
                now.len(),
                next.len()
            )));
        }
        samples.push(Sample { obs, action, now, next: next.clone() });
        if done {
            obs = env.reset(Some(rng.next_u64()));
            now = env.constraint_values();
        } else {
            obs = after;
            now = next;
        }
    }
    Ok(samples)
}

/// One signal's network with its scale, for predictions.
struct SignalModel<'a> {
    net: &'a Mlp,
    scale: f64,
    act_dim: usize,
    drift: bool,
}

impl SignalModel<'_> {
    /// The predicted change of each transition in `rows` (in the signal's units).
    fn predict(&self, samples: &[Sample], rows: &[usize]) -> Vec<f64> {
        let mut tape = Tape::default();
        let obs: Vec<f32> = rows.iter().flat_map(|&k| samples[k].obs.iter().copied()).collect();
        let u = self.net.forward(&obs, rows.len(), &mut tape);
        let width = self.act_dim + usize::from(self.drift);
        rows.iter()
            .enumerate()
            .map(|(r, &k)| {
                normalised_change(&u[r * width..(r + 1) * width], &samples[k].action, self.drift) * self.scale
            })
            .collect()
    }

    /// The held-out fit on `held` of signal `i`.
    fn score(
        &self,
        name: &str,
        samples: &[Sample],
        n_train: usize,
        held: &[usize],
        i: usize,
        train_loss: f64,
    ) -> SignalFit {
        let predicted = self.predict(samples, held);
        let change: Vec<f64> = held.iter().map(|&k| samples[k].next[i] - samples[k].now[i]).collect();
        let next: Vec<f64> = held.iter().map(|&k| samples[k].next[i]).collect();
        let sse: f64 = predicted.iter().zip(&change).map(|(p, c)| (p - c).powi(2)).sum();
        let r2 = |truth: &[f64]| {
            let mean = truth.iter().sum::<f64>() / truth.len() as f64;
            let sst: f64 = truth.iter().map(|t| (t - mean).powi(2)).sum();
            if sst > 0.0 { 1.0 - sse / sst } else { f64::NAN }
        };
        SignalFit {
            signal: name.to_string(),
            train_samples: n_train,
            held_out_samples: held.len(),
            train_loss,
            held_out_loss: sse / held.len() as f64 / (self.scale * self.scale),
            r2_change: r2(&change),
            r2_next: r2(&next),
        }
    }
}

/// A network's predicted change for `action`, in units of the signal's scale: w·a, plus f with
/// `drift` (`out` holds w and then f).
fn normalised_change(out: &[f32], action: &[f32], drift: bool) -> f64 {
    let linear: f64 = out.iter().zip(action).map(|(w, a)| f64::from(w * a)).sum();
    if drift { linear + f64::from(out[action.len()]) } else { linear }
}

/// Fit signal `i`'s network on the `train` transitions; returns the last epoch's mean loss.
fn fit_signal(
    net: &mut Mlp,
    samples: &[Sample],
    train: &[usize],
    i: usize,
    scale: f64,
    cfg: &ModelConfig,
    rng: &mut Rng,
) -> Result<f64> {
    let act_dim = samples[0].action.len();
    let width = act_dim + usize::from(cfg.drift);
    let mut adam = Adam::new(AdamConfig::with_lr(cfg.lr), net.num_params());
    let mut tape = Tape::default();
    let mut grads = vec![0.0f32; net.num_params()];
    let mut order = train.to_vec();
    let mut last = f64::NAN;
    for _ in 0..cfg.epochs {
        for k in (1..order.len()).rev() {
            order.swap(k, (rng.next_u64() % (k as u64 + 1)) as usize);
        }
        let (mut total, mut count) = (0.0, 0usize);
        for batch in order.chunks(cfg.batch_size) {
            let obs: Vec<f32> = batch.iter().flat_map(|&k| samples[k].obs.iter().copied()).collect();
            let u = net.forward(&obs, batch.len(), &mut tape).to_vec();
            // L = mean((Δ/σ − f − wᵀa)²): ∂L/∂w_j = −2e·a_j/B, ∂L/∂f = −2e/B.
            let mut d_out = vec![0.0f32; batch.len() * width];
            for (r, &k) in batch.iter().enumerate() {
                let s = &samples[k];
                let out = &u[r * width..(r + 1) * width];
                let e = normalised_change(out, &s.action, cfg.drift) - (s.next[i] - s.now[i]) / scale;
                total += e * e;
                let g = 2.0 * e / batch.len() as f64;
                for j in 0..act_dim {
                    d_out[r * width + j] = (g * f64::from(s.action[j])) as f32;
                }
                if cfg.drift {
                    d_out[r * width + act_dim] = g as f32;
                }
            }
            count += batch.len();
            net.backward(&obs, &mut tape, &d_out, Some(&mut grads), None);
            if grads.iter().any(|g| !g.is_finite()) {
                return Err(Error::NonFinite {
                    step: None,
                    what: format!("safety layer model gradient of signal {i}"),
                });
            }
            adam.step(net.params_mut(), &grads)?;
        }
        last = total / count as f64;
    }
    Ok(last)
}
