//! The fast path under [`super::Sac::update`]: the lanes, tapes and scratch buffers that the
//! update's named steps call, so that the update itself reads as its algorithm.
//!
//! Every critic network (Q₁, Q₂ and, with a constraint, the cost networks) is a
//! [`CriticNet`] over rows of `[obs, act]`; the engine builds those rows once per batch, runs
//! the networks of each phase on two lanes ([`on_lanes`]: even-indexed networks on lane 0, odd on
//! lane 1) and turns their input gradients into the actor's action gradient. Results do not
//! depend on the thread count: the networks are independent, and each one's arithmetic is the
//! same on either lane.

use crate::buffer::Batch;
use crate::nn::critic::{Job, on_lanes};
use crate::nn::quantile_critic::Sampled;
use crate::nn::{ActorSample, CriticNet, Parallel, SquashedGaussianActor, Tape, concat_rows};
use crate::{Error, Result};
use rand_distr::{Distribution, StandardNormal};

/// The lanes and the buffers of one learner's updates.
#[derive(Debug)]
pub(crate) struct Engine {
    parallel: Parallel,
    buffers: Buffers,
}

/// Everything an update writes besides the networks, kept between updates (no allocation once
/// warm).
#[derive(Debug, Default)]
pub(crate) struct Buffers {
    obs_dim: usize,
    act_dim: usize,
    noise_next: Vec<f32>,
    noise_cur: Vec<f32>,
    tape_next: Tape,
    tape_cur: Tape,
    tape_act: Tape,
    /// a′ ~ π(·|s′), for the targets.
    next: ActorSample,
    /// ã ~ π(·|s), for the actor loss.
    cur: ActorSample,
    /// Rows `[s, a]`, `[s′, a′]` and `[s, ã]`.
    x: Vec<f32>,
    x_next: Vec<f32>,
    x_pi: Vec<f32>,
    /// Each critic network's gradient with respect to its input at `[s, ã]`.
    dx: Vec<Vec<f32>>,
    d_action: Vec<f32>,
    d_log_prob: Vec<f32>,
    action: Vec<f32>,
}

/// The engine inside one update ([`Engine::run`]): its lanes and its buffers.
pub(crate) struct Lanes<'a> {
    parallel: &'a Parallel,
    b: &'a mut Buffers,
}

impl Engine {
    /// An engine on `threads` lanes for a learner of `obs_dim` observations and `act_dim` actions.
    pub(crate) fn new(threads: usize, obs_dim: usize, act_dim: usize) -> Result<Self> {
        Ok(Self { parallel: Parallel::new(threads)?, buffers: Buffers { obs_dim, act_dim, ..Buffers::default() } })
    }

    /// Run one update's steps `f` inside the lanes' thread pool.
    pub(crate) fn run<R: Send>(&mut self, f: impl FnOnce(&mut Lanes<'_>) -> R + Send) -> R {
        let Self { parallel, buffers } = self;
        let parallel: &Parallel = parallel;
        parallel.install(|| f(&mut Lanes { parallel, b: buffers }))
    }

    /// The policy's action for one observation, in [−1, 1]: tanh(μ) if `deterministic`, else a
    /// sample with standard-normal noise from `rng`.
    pub(crate) fn act<R: rand::Rng + ?Sized>(
        &mut self,
        actor: &SquashedGaussianActor,
        obs: &[f32],
        deterministic: bool,
        rng: &mut R,
    ) -> Vec<f32> {
        let b = &mut self.buffers;
        if deterministic {
            actor.deterministic(obs, 1, &mut b.tape_act, &mut b.action);
        } else {
            draw_noise(&mut b.noise_cur, b.act_dim, rng);
            let mut sample = ActorSample::default();
            actor.sample(obs, 1, &b.noise_cur, &mut b.tape_act, &mut sample);
            b.action = sample.action;
        }
        b.action.clone()
    }
}

/// `noise` ← `len` standard normals from `rng`.
fn draw_noise<R: rand::Rng + ?Sized>(noise: &mut Vec<f32>, len: usize, rng: &mut R) {
    noise.clear();
    noise.extend((0..len).map(|_| -> f32 { StandardNormal.sample(&mut *rng) }));
}

impl Lanes<'_> {
    /// Draw the reparameterisation noise (a′ first, then ã: `batch·act_dim` standard normals
    /// each, from `rng`), sample a′ ~ π(·|s′) and ã ~ π(·|s) from `actor` on the two lanes, and
    /// build the critics' input rows `[s, a]`, `[s′, a′]`, `[s, ã]`. Lane 1 draws ã's noise
    /// while lane 0 samples a′ (after a′'s noise, so the draws keep their order), and each lane
    /// builds the rows of its own sample.
    pub(crate) fn sample_actions<R: rand::Rng + Send + ?Sized>(
        &mut self,
        actor: &SquashedGaussianActor,
        batch: &Batch,
        rng: &mut R,
    ) {
        let Buffers {
            obs_dim: od,
            act_dim: ad,
            noise_next,
            noise_cur,
            tape_next,
            tape_cur,
            next,
            cur,
            x,
            x_next,
            x_pi,
            ..
        } = &mut *self.b;
        let (n, od, ad) = (batch.size, *od, *ad);
        draw_noise(noise_next, n * ad, rng);
        self.parallel.join(
            || {
                actor.sample(&batch.next_obs, n, noise_next, tape_next, next);
                concat_rows(&batch.next_obs, od, &next.action, ad, x_next);
                concat_rows(&batch.obs, od, &batch.act, ad, x);
            },
            || {
                draw_noise(noise_cur, n * ad, rng);
                actor.sample(&batch.obs, n, noise_cur, tape_cur, cur);
                concat_rows(&batch.obs, od, &cur.action, ad, x_pi);
            },
        );
    }

    /// log π(a′|s′) of the target actions.
    pub(crate) fn next_log_prob(&self) -> &[f32] {
        &self.b.next.log_prob
    }

    /// log π(ã|s) of the actor-loss actions.
    pub(crate) fn log_prob(&self) -> &[f32] {
        &self.b.cur.log_prob
    }

    /// a′, ã and the lanes, for a critic that builds its own input rows (the quantile critic's
    /// `[s, a, cos(π·i·τ)]`).
    pub(crate) fn sampled(&self) -> Sampled<'_> {
        Sampled { next_actions: &self.b.next.action, actions: &self.b.cur.action, lanes: self.parallel }
    }

    /// Every network at `[s, a]` and its target copy at `[s′, a′]`.
    pub(crate) fn forward(&self, nets: Vec<&mut CriticNet>) {
        let (x, x_next) = (&self.b.x, &self.b.x_next);
        let n = self.b.cur.log_prob.len();
        // The closure cannot fail; on_lanes's error path is unused here.
        let _ = on_lanes(self.parallel, nets, |_, net| {
            net.forward_target(x_next, n);
            net.forward(x, n);
            Ok(())
        });
    }

    /// One Adam step of every network on its loss gradient (at `[s, a]`), then its forward pass
    /// at `[s, ã]` with the new parameters, for the actor loss.
    pub(crate) fn step(&self, jobs: Vec<Job<'_>>) -> Result<()> {
        let (x, x_pi) = (&self.b.x, &self.b.x_pi);
        let n = self.b.cur.log_prob.len();
        on_lanes(self.parallel, jobs, |_, (net, d, name)| {
            net.backward_step(x, d, name)?;
            net.forward(x_pi, n);
            Ok(())
        })
    }

    /// ∂L/∂ã of the actor loss: the action columns of every network's input gradient at
    /// `[s, ã]` for its output gradient, summed.
    pub(crate) fn action_grads(&mut self, jobs: Vec<Job<'_>>) -> Result<()> {
        let b = &mut *self.b;
        let (od, ad) = (b.obs_dim, b.act_dim);
        let n = b.cur.log_prob.len();
        b.dx.resize_with(jobs.len(), Vec::new);
        for dx in &mut b.dx {
            dx.resize(n * (od + ad), 0.0);
        }
        let x_pi = &b.x_pi;
        on_lanes(self.parallel, jobs.into_iter().zip(b.dx.iter_mut()), |_, ((net, d, _), dx)| {
            net.backward_input(x_pi, d, dx);
            Ok(())
        })?;
        b.d_action.clear();
        b.d_action.resize(n * ad, 0.0);
        for dx in &b.dx {
            for (d_row, x_row) in b.d_action.chunks_exact_mut(ad).zip(dx.chunks_exact(od + ad)) {
                for (d, g) in d_row.iter_mut().zip(&x_row[od..]) {
                    *d += g;
                }
            }
        }
        Ok(())
    }

    /// Add `d` (`[batch, act_dim]`) to ∂L/∂ã after [`Lanes::action_grads`]: the actor-loss
    /// gradient of a critic whose networks do not read the engine's rows.
    pub(crate) fn add_action_grads(&mut self, d: &[f32]) -> Result<()> {
        let b = &mut *self.b;
        if d.len() != b.d_action.len() {
            return Err(Error::Shape(format!(
                "an action gradient of {} values for {} actions of this batch",
                d.len(),
                b.d_action.len()
            )));
        }
        for (a, g) in b.d_action.iter_mut().zip(d) {
            *a += g;
        }
        Ok(())
    }

    /// One Adam step of the actor for ∂L/∂ã (from [`Lanes::action_grads`]) and ∂L/∂log π = α/n.
    pub(crate) fn step_actor(&mut self, actor: &mut SquashedGaussianActor, obs: &[f32], alpha: f32) -> Result<()> {
        let b = &mut *self.b;
        let n = b.cur.log_prob.len();
        if b.d_action.len() != n * b.act_dim {
            return Err(Error::Shape("the actor step needs the action gradients of this batch".into()));
        }
        b.d_log_prob.clear();
        b.d_log_prob.resize(n, alpha / n as f32);
        actor.backward_step(obs, &mut b.tape_cur, &mut b.cur, &b.d_action, &b.d_log_prob, self.parallel)
    }

    /// Polyak averaging `target ← (1 − τ)·target + τ·online` of every network.
    pub(crate) fn soft_update(&self, nets: Vec<&mut CriticNet>, tau: f32) {
        let _ = on_lanes(self.parallel, nets, |_, net| {
            net.soft_update(tau);
            Ok(())
        });
    }
}
