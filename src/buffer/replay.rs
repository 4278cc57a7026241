//! A columnar replay buffer: one flat `Vec<f32>` per field, so a batch is a handful of row
//! copies and one contiguous slice per field.
//!
//! `terminated` and `truncated` are kept apart: value bootstraps are masked by `terminated`
//! only, and a truncated transition stores its true next observation (not the reset one), as
//! CleanRL's "handle `final_observation`" step does.

use crate::envs::Rng;
use crate::{Error, Result};
use candle_core::{Device, Tensor};
use std::collections::HashMap;

/// One transition to store. Slices are copied.
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    /// Observation s, `[obs_dim]`.
    pub obs: &'a [f32],
    /// Action a as the learner produced it (for SAC, in [−1, 1]), `[act_dim]`.
    pub act: &'a [f32],
    /// Reward r.
    pub reward: f64,
    /// Cost c.
    pub cost: f64,
    /// The true next observation s′ (also on truncation), `[obs_dim]`.
    pub next_obs: &'a [f32],
    /// s′ is terminal: do not bootstrap.
    pub terminated: bool,
    /// The episode was cut by a time limit after this step (bootstrap anyway).
    pub truncated: bool,
}

/// A sampled batch: contiguous row-major columns, reused between samples.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub size: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// `[size, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[size, act_dim]`.
    pub act: Vec<f32>,
    /// `[size]`.
    pub reward: Vec<f32>,
    /// `[size]`.
    pub cost: Vec<f32>,
    /// `[size, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// `[size]`, 1.0 where s′ is terminal.
    pub terminated: Vec<f32>,
}

impl Batch {
    /// Check the columns agree with `size`, `obs_dim` and `act_dim` and every value is finite;
    /// errors name the column and row.
    pub fn validate(&self) -> Result<()> {
        let expect = [
            ("obs", self.obs.len(), self.size * self.obs_dim),
            ("act", self.act.len(), self.size * self.act_dim),
            ("reward", self.reward.len(), self.size),
            ("cost", self.cost.len(), self.size),
            ("next_obs", self.next_obs.len(), self.size * self.obs_dim),
            ("terminated", self.terminated.len(), self.size),
        ];
        for (name, got, want) in expect {
            if got != want {
                return Err(Error::Shape(format!("batch column {name} has {got} values, expected {want}")));
            }
        }
        for (name, col, width) in [
            ("obs", &self.obs, self.obs_dim),
            ("act", &self.act, self.act_dim),
            ("reward", &self.reward, 1),
            ("cost", &self.cost, 1),
            ("next_obs", &self.next_obs, self.obs_dim),
        ] {
            // The vectorised check first; the scan for the position only on failure.
            if crate::nn::kernels::all_finite(col) {
                continue;
            }
            if let Some(i) = col.iter().position(|v| !v.is_finite()) {
                return Err(Error::InvalidArgument(format!(
                    "batch column {name} has a non-finite value {} at row {}",
                    col[i],
                    i / width.max(1)
                )));
            }
        }
        Ok(())
    }
}

/// A ring buffer of transitions with uniform sampling.
///
/// ```
/// use tailsafe::buffer::{Batch, ReplayBuffer, Transition};
/// use tailsafe::envs::Rng;
/// let mut buf = ReplayBuffer::new(100, 2, 1)?;
/// let t = Transition { obs: &[0.0, 1.0], act: &[0.5], reward: 1.0, cost: 0.0, next_obs: &[1.0, 1.0], terminated: false, truncated: false };
/// buf.push(&t)?;
/// let mut batch = Batch::default();
/// buf.sample_into(4, &mut Rng::seed_from(0), &mut batch)?;
/// assert_eq!(batch.reward, vec![1.0; 4]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    cost: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    truncated: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions. Memory grows with use up to the capacity.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self> {
        if capacity == 0 || obs_dim == 0 || act_dim == 0 {
            return Err(Error::InvalidConfig(format!(
                "replay buffer capacity {capacity}, obs_dim {obs_dim} and act_dim {act_dim} must all be at least 1"
            )));
        }
        // Every index into a full buffer must be representable (the columns grow with use, so
        // a large capacity allocates nothing up front; the trainer estimates the memory).
        let row = obs_dim.checked_mul(2).and_then(|o| o.checked_add(act_dim));
        if row.and_then(|r| r.checked_mul(capacity)).is_none() {
            return Err(Error::InvalidConfig(format!(
                "replay buffer capacity {capacity} × (obs_dim {obs_dim}, act_dim {act_dim}) overflows an index"
            )));
        }
        Ok(Self {
            capacity,
            obs_dim,
            act_dim,
            len: 0,
            next: 0,
            obs: Vec::new(),
            act: Vec::new(),
            reward: Vec::new(),
            cost: Vec::new(),
            next_obs: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
        })
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The most transitions kept (older ones are overwritten).
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Store a transition (overwriting the oldest when full). Lengths and finiteness are
    /// checked; a rejected transition leaves the buffer unchanged.
    pub fn push(&mut self, t: &Transition<'_>) -> Result<()> {
        if t.obs.len() != self.obs_dim || t.next_obs.len() != self.obs_dim || t.act.len() != self.act_dim {
            return Err(Error::Shape(format!(
                "transition has obs {}, next_obs {} and act {} values; the buffer stores {} and {}",
                t.obs.len(),
                t.next_obs.len(),
                t.act.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let finite = t.obs.iter().chain(t.next_obs).chain(t.act).all(|v| v.is_finite());
        if !finite || !t.reward.is_finite() || !t.cost.is_finite() {
            return Err(Error::InvalidArgument(format!(
                "transition has a non-finite value (reward {}, cost {}, or an observation/action entry)",
                t.reward, t.cost
            )));
        }
        let (o, a) = (self.obs_dim, self.act_dim);
        let rows = self.reward.len();
        if rows < self.capacity && self.next == rows {
            self.obs.extend_from_slice(t.obs);
            self.act.extend_from_slice(t.act);
            self.next_obs.extend_from_slice(t.next_obs);
            self.reward.push(t.reward as f32);
            self.cost.push(t.cost as f32);
            self.terminated.push(f32::from(u8::from(t.terminated)));
            self.truncated.push(f32::from(u8::from(t.truncated)));
        } else {
            let i = self.next;
            self.obs[i * o..(i + 1) * o].copy_from_slice(t.obs);
            self.act[i * a..(i + 1) * a].copy_from_slice(t.act);
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(t.next_obs);
            self.reward[i] = t.reward as f32;
            self.cost[i] = t.cost as f32;
            self.terminated[i] = f32::from(u8::from(t.terminated));
            self.truncated[i] = f32::from(u8::from(t.truncated));
        }
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// Sample `size` transitions uniformly with replacement into `batch` (no allocation once
    /// `batch` has grown to size).
    pub fn sample_into(&self, size: usize, rng: &mut Rng, batch: &mut Batch) -> Result<()> {
        if self.len == 0 {
            return Err(Error::InvalidArgument("cannot sample from an empty replay buffer".into()));
        }
        if size == 0 {
            return Err(Error::InvalidArgument("batch size is 0".into()));
        }
        let (o, a) = (self.obs_dim, self.act_dim);
        batch.size = size;
        batch.obs_dim = o;
        batch.act_dim = a;
        batch.obs.clear();
        batch.act.clear();
        batch.next_obs.clear();
        batch.reward.clear();
        batch.cost.clear();
        batch.terminated.clear();
        for _ in 0..size {
            // Lemire's multiply-shift: uniform over [0, len) without modulo bias for len < 2^32.
            let i = (((rng.next_u64() >> 32) * self.len as u64) >> 32) as usize;
            batch.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            batch.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            batch.next_obs.extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            batch.reward.push(self.reward[i]);
            batch.cost.push(self.cost[i]);
            batch.terminated.push(self.terminated[i]);
        }
        Ok(())
    }

    /// The columns as named tensors (`replay.obs`, ...) plus a metadata tensor, for checkpoints.
    pub fn tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let dev = Device::Cpu;
        let n = self.obs.len() / self.obs_dim;
        let meta = [self.capacity as i64, self.obs_dim as i64, self.act_dim as i64, self.len as i64, self.next as i64];
        Ok(vec![
            ("replay.meta".into(), Tensor::from_slice(&meta, 5, &dev)?),
            ("replay.obs".into(), Tensor::from_slice(&self.obs, (n, self.obs_dim), &dev)?),
            ("replay.act".into(), Tensor::from_slice(&self.act, (n, self.act_dim), &dev)?),
            ("replay.next_obs".into(), Tensor::from_slice(&self.next_obs, (n, self.obs_dim), &dev)?),
            ("replay.reward".into(), Tensor::from_slice(&self.reward, n, &dev)?),
            ("replay.cost".into(), Tensor::from_slice(&self.cost, n, &dev)?),
            ("replay.terminated".into(), Tensor::from_slice(&self.terminated, n, &dev)?),
            ("replay.truncated".into(), Tensor::from_slice(&self.truncated, n, &dev)?),
        ])
    }

    /// Rebuild a buffer from [`ReplayBuffer::tensors`]; shapes are checked against each other
    /// and against the expected dimensions.
    pub fn from_tensors(tensors: &HashMap<String, Tensor>, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let get =
            |name: &str| tensors.get(name).ok_or_else(|| Error::Checkpoint(format!("replay tensor {name} is missing")));
        let meta = get("replay.meta")?.to_vec1::<i64>()?;
        let [capacity, o, a, len, next] = meta[..] else {
            return Err(Error::Checkpoint(format!("replay.meta has {} entries, expected 5", meta.len())));
        };
        let index = |name: &str, v: i64| {
            usize::try_from(v).map_err(|_| Error::Checkpoint(format!("replay.meta {name} = {v} is not an index")))
        };
        let (capacity, len, next) = (index("capacity", capacity)?, index("len", len)?, index("next", next)?);
        if index("obs_dim", o)? != obs_dim || index("act_dim", a)? != act_dim {
            return Err(Error::Checkpoint(format!(
                "replay buffer stores obs {o} / act {a}, but the learner has {obs_dim} / {act_dim}"
            )));
        }
        let mut buf = Self::new(capacity, obs_dim, act_dim).map_err(|e| Error::Checkpoint(e.to_string()))?;
        let col = |name: &str| -> Result<Vec<f32>> { Ok(get(name)?.flatten_all()?.to_vec1::<f32>()?) };
        buf.obs = col("replay.obs")?;
        buf.act = col("replay.act")?;
        buf.next_obs = col("replay.next_obs")?;
        buf.reward = col("replay.reward")?;
        buf.cost = col("replay.cost")?;
        buf.terminated = col("replay.terminated")?;
        buf.truncated = col("replay.truncated")?;
        let rows = buf.reward.len();
        let consistent = buf.obs.len() == rows * obs_dim
            && buf.next_obs.len() == rows * obs_dim
            && buf.act.len() == rows * act_dim
            && buf.cost.len() == rows
            && buf.terminated.len() == rows
            && buf.truncated.len() == rows
            && rows <= buf.capacity
            && len == rows
            && next < buf.capacity
            && (rows == buf.capacity || next == rows);
        if !consistent {
            return Err(Error::Checkpoint(format!(
                "replay buffer columns are inconsistent ({rows} rows, len {len}, next {next}, capacity {capacity})"
            )));
        }
        buf.len = rows;
        buf.next = next;
        Ok(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: f32) -> ([f32; 2], [f32; 1], [f32; 2]) {
        ([v, v], [v], [v + 1.0, v + 1.0])
    }

    #[test]
    fn ring_overwrites_oldest_and_keeps_columns_aligned() -> Result<()> {
        let mut buf = ReplayBuffer::new(3, 2, 1)?;
        for k in 0..5 {
            let (o, a, n) = t(k as f32);
            buf.push(&Transition {
                obs: &o,
                act: &a,
                reward: k as f64,
                cost: 2.0 * k as f64,
                next_obs: &n,
                terminated: k == 4,
                truncated: false,
            })?;
        }
        assert_eq!(buf.len(), 3);
        let mut batch = Batch::default();
        buf.sample_into(64, &mut Rng::seed_from(1), &mut batch)?;
        batch.validate()?;
        for i in 0..64 {
            let r = batch.reward[i];
            assert!((2.0..=4.0).contains(&r), "only the last three remain");
            assert_eq!(batch.obs[2 * i], r);
            assert_eq!(batch.act[i], r);
            assert_eq!(batch.next_obs[2 * i], r + 1.0);
            assert_eq!(batch.cost[i], 2.0 * r);
            assert_eq!(batch.terminated[i], if r == 4.0 { 1.0 } else { 0.0 });
        }
        Ok(())
    }

    #[test]
    fn bad_transitions_are_rejected_and_change_nothing() -> Result<()> {
        let mut buf = ReplayBuffer::new(3, 2, 1)?;
        let bad_len = Transition {
            obs: &[0.0],
            act: &[0.0],
            reward: 0.0,
            cost: 0.0,
            next_obs: &[0.0, 0.0],
            terminated: false,
            truncated: false,
        };
        assert!(buf.push(&bad_len).is_err());
        let nan = Transition { obs: &[0.0, f32::NAN], ..bad_len };
        assert!(buf.push(&nan).is_err());
        let inf_cost = Transition { obs: &[0.0, 0.0], cost: f64::INFINITY, ..bad_len };
        let err = buf.push(&inf_cost).expect_err("inf cost");
        assert!(err.to_string().contains("cost inf"), "{err}");
        assert!(buf.is_empty());
        assert!(buf.sample_into(1, &mut Rng::seed_from(0), &mut Batch::default()).is_err());
        Ok(())
    }

    #[test]
    fn a_batch_with_a_non_finite_value_is_refused_naming_its_column_and_row() {
        let rows = 40;
        let batch = Batch {
            size: rows,
            obs_dim: 3,
            act_dim: 2,
            obs: vec![0.5; rows * 3],
            act: vec![-0.5; rows * 2],
            reward: vec![1.0; rows],
            cost: vec![0.0; rows],
            next_obs: vec![0.25; rows * 3],
            terminated: vec![0.0; rows],
        };
        assert!(batch.validate().is_ok());
        // Past the first 16 elements (the vectorised check's first block) and at the very end.
        for (column, index, value, row) in [
            ("next_obs", 3 * 29 + 2, f32::NAN, 29),
            ("act", 2 * 39 + 1, f32::NEG_INFINITY, 39),
            ("reward", 17, f32::INFINITY, 17),
            ("obs", 0, f32::NAN, 0),
        ] {
            let mut bad = batch.clone();
            let col = match column {
                "next_obs" => &mut bad.next_obs,
                "act" => &mut bad.act,
                "reward" => &mut bad.reward,
                _ => &mut bad.obs,
            };
            col[index] = value;
            let err = bad.validate().expect_err(column).to_string();
            assert!(
                err.contains(&format!("batch column {column} has a non-finite value {value} at row {row}")),
                "{err}"
            );
        }
    }

    #[test]
    fn a_buffer_size_of_i64_max_does_not_overflow() -> Result<()> {
        // A capacity whose full columns cannot be indexed is an error naming it…
        let err = ReplayBuffer::new(i64::MAX as usize, 2, 1).expect_err("overflow");
        assert!(err.to_string().contains("9223372036854775807"), "{err}");
        // …and a large one that can grows with use, allocating nothing up front.
        let mut buf = ReplayBuffer::new(1 << 40, 2, 1)?;
        let (o, a, n) = t(1.0);
        let tr =
            Transition { obs: &o, act: &a, reward: 1.0, cost: 0.0, next_obs: &n, terminated: false, truncated: false };
        buf.push(&tr)?;
        buf.push(&tr)?;
        assert_eq!(buf.len(), 2);
        Ok(())
    }

    #[test]
    fn a_replay_meta_with_negative_or_inconsistent_counters_is_refused() -> Result<()> {
        let mut buf = ReplayBuffer::new(4, 2, 1)?;
        let (o, a, n) = t(1.0);
        buf.push(&Transition {
            obs: &o,
            act: &a,
            reward: 1.0,
            cost: 0.0,
            next_obs: &n,
            terminated: false,
            truncated: false,
        })?;
        let mut map: HashMap<_, _> = buf.tensors()?.into_iter().collect();
        for meta in [[-1i64, 2, 1, 1, 1], [4, 2, 1, 1, 3], [i64::MAX, 2, 1, 1, 1]] {
            map.insert("replay.meta".into(), Tensor::from_slice(&meta, 5, &Device::Cpu)?);
            assert!(ReplayBuffer::from_tensors(&map, 2, 1).is_err(), "{meta:?}");
        }
        Ok(())
    }

    #[test]
    fn tensors_round_trip() -> Result<()> {
        let mut buf = ReplayBuffer::new(4, 2, 1)?;
        for k in 0..6 {
            let (o, a, n) = t(k as f32);
            buf.push(&Transition {
                obs: &o,
                act: &a,
                reward: k as f64,
                cost: 0.5,
                next_obs: &n,
                terminated: false,
                truncated: k == 5,
            })?;
        }
        let map: HashMap<_, _> = buf.tensors()?.into_iter().collect();
        let back = ReplayBuffer::from_tensors(&map, 2, 1)?;
        assert_eq!(back, buf);
        assert!(ReplayBuffer::from_tensors(&map, 3, 1).is_err());
        Ok(())
    }
}
