//! The stochastic obstacle grid world of Chow, Nachum, Duenez-Guzman & Ghavamzadeh, "A
//! Lyapunov-based Approach to Safe Reinforcement Learning" (NeurIPS 2018, arXiv 1805.07708, §6.1).
//!
//! The agent walks on an N×N grid toward a known goal with four actions (0 up, 1 down, 2 left,
//! 3 right). With probability δ ([`GridWorldConfig::slip_probability`]) the move is replaced by one
//! in a uniformly random direction (any of the four, the intended one included); a move off the
//! grid leaves the agent where it is. Every move earns [`GridWorldConfig::step_reward`] (−1, the
//! fuel), entering the goal earns [`GridWorldConfig::goal_reward`] (+1000) on top and ends the
//! episode, and entering an obstacle cell costs [`GridWorldConfig::obstacle_cost`] (1). Obstacles
//! do not block: the agent may cross them, paying the cost. The CMDP's constraint is on the
//! expected number of obstacle entries, at most d₀ ([`GridWorldConfig::cost_limit`]).
//!
//! **Layout.** Every interior row (all but the first and the last) holds an obstacle in each cell
//! independently with probability ρ ([`GridWorldConfig::obstacle_density`]); the goal is a random
//! cell of the top row and the start the bottom-right corner, so the start is always safe. The
//! layout is drawn from the `layout_seed` given to [`GridWorld::new`]; `reset(seed)` seeds only the
//! slips, so one layout is one fixed CMDP whose [`TabularModel`] the model-based methods read.
//! [`GridWorld::from_layout`] builds a hand-drawn layout instead.
//!
//! **Observations** are a one-hot encoding of the agent's cell (length N², the "discrete
//! observation" variant of the paper's §6.2; the paper's image variant is not implemented). The
//! model's state index of cell (row, column) is `row * width + column`.
//!
//! **Values we chose.** d₀ = 5 is one of the two thresholds of the paper's §6.2 (d₀ ∈ {1, 5}).
//! The defaults N = 25 and δ = 0.05 are our reading of the paper's §6.1; we could not check them
//! against the text while writing this, so treat them as our choice. The paper's CMDP ends at the
//! goal (a stopping time); for learners that need one we add a time limit,
//! [`GridWorldConfig::max_episode_steps`] = 200, which the tabular model does not contain.
//!
//! ```
//! use tailsafe_envs::{GridWorld, GridWorldConfig, TabularEnv};
//! let env = GridWorld::new(GridWorldConfig { obstacle_density: 0.2, ..GridWorldConfig::default() }, 1)?;
//! let model = env.model();
//! assert_eq!(model.n_states(), 25 * 25);
//! assert_eq!(model.initial_state(), 25 * 25 - 1);
//! # Ok::<(), tailsafe_envs::EnvError>(())
//! ```

use crate::tabular::TabularModel;
use crate::{BoxSpace, DiscreteEnv, EnvError, EnvMode, Rng, Step, StepInfo, TabularEnv, check_running};
use serde::{Deserialize, Serialize};

/// The four moves as (row, column) offsets: up, down, left, right.
const MOVES: [(isize, isize); 4] = [(-1, 0), (1, 0), (0, -1), (0, 1)];

/// The configuration of a [`GridWorld`]. Defaults follow Chow et al. (2018, §6.1) as described in
/// the module documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridWorldConfig {
    /// The side N of the N×N grid (random layouts only). Default 25.
    pub size: usize,
    /// δ: the probability that a move goes in a uniformly random direction instead. Default 0.05.
    pub slip_probability: f64,
    /// ρ: the probability that an interior cell is an obstacle (the paper sweeps ρ ∈ [0, 0.5]).
    /// Default 0.3.
    pub obstacle_density: f64,
    /// The reward of every move (the paper's fuel cost of 1). Default −1.
    pub step_reward: f64,
    /// The reward for entering the goal, added to the move's reward; the episode terminates there.
    /// Default 1000.
    pub goal_reward: f64,
    /// The constraint cost of entering an obstacle cell. Default 1.
    pub obstacle_cost: f64,
    /// d₀: the limit on the expected total constraint cost (obstacle entries). Default 5 (§6.2).
    pub cost_limit: f64,
    /// The time limit of an episode of the environment (not part of the tabular model). Default 200.
    pub max_episode_steps: usize,
}

impl Default for GridWorldConfig {
    fn default() -> Self {
        Self {
            size: 25,
            slip_probability: 0.05,
            obstacle_density: 0.3,
            step_reward: -1.0,
            goal_reward: 1000.0,
            obstacle_cost: 1.0,
            cost_limit: 5.0,
            max_episode_steps: 200,
        }
    }
}

impl GridWorldConfig {
    /// Check every field; the error names the bad value.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |m: String| Err(EnvError::InvalidConfig(m));
        if self.size < 2 {
            return bad(format!("grid_world.size is {}; the grid needs at least 2x2 cells", self.size));
        }
        if !(0.0..=1.0).contains(&self.slip_probability) {
            return bad(format!("grid_world.slip_probability is {}; it must lie in [0, 1]", self.slip_probability));
        }
        if !(0.0..=1.0).contains(&self.obstacle_density) {
            return bad(format!("grid_world.obstacle_density is {}; it must lie in [0, 1]", self.obstacle_density));
        }
        for (name, v) in [("step_reward", self.step_reward), ("goal_reward", self.goal_reward)] {
            if !v.is_finite() {
                return bad(format!("grid_world.{name} is {v}; it must be finite"));
            }
        }
        for (name, v) in [("obstacle_cost", self.obstacle_cost), ("cost_limit", self.cost_limit)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("grid_world.{name} is {v}; it must be finite and >= 0"));
            }
        }
        if self.max_episode_steps == 0 {
            return bad("grid_world.max_episode_steps is 0; an episode needs at least one step".into());
        }
        Ok(())
    }
}

/// The grid world of Chow et al. (2018, §6.1): a [`DiscreteEnv`] with its exact [`TabularModel`].
#[derive(Clone, Debug)]
pub struct GridWorld {
    cfg: GridWorldConfig,
    height: usize,
    width: usize,
    obstacles: Vec<bool>,
    goal: usize,
    start: usize,
    model: TabularModel,
    observation_space: BoxSpace,
    rng: Rng,
    position: usize,
    steps: usize,
    ended: Option<bool>,
}

impl GridWorld {
    /// A random layout (see the module documentation) of `cfg.size`² cells drawn from `layout_seed`.
    pub fn new(cfg: GridWorldConfig, layout_seed: u64) -> Result<Self, EnvError> {
        cfg.validate()?;
        let n = cfg.size;
        let mut rng = Rng::seed_from(layout_seed);
        let mut obstacles = vec![false; n * n];
        for row in 1..n - 1 {
            for col in 0..n {
                obstacles[row * n + col] = rng.uniform() < cfg.obstacle_density;
            }
        }
        // The goal is a cell of the top row, whose state index is its column.
        let goal = ((rng.uniform() * n as f64) as usize).min(n - 1);
        Self::build(cfg, n, n, obstacles, goal, n * n - 1)
    }

    /// A hand-drawn layout: one string per row, `.` a free cell, `#` an obstacle, `G` the goal and
    /// `S` the start (exactly one of each of the last two). `cfg.size` and `cfg.obstacle_density`
    /// are ignored; every other field applies.
    pub fn from_layout(cfg: GridWorldConfig, rows: &[&str]) -> Result<Self, EnvError> {
        cfg.validate()?;
        let bad = |m: String| Err(EnvError::InvalidConfig(m));
        let height = rows.len();
        let width = rows.first().map_or(0, |r| r.chars().count());
        if height == 0 || width == 0 || height * width < 2 {
            return bad(format!("grid layout is {height}x{width}; it needs at least two cells"));
        }
        let (mut obstacles, mut goal, mut start) = (Vec::with_capacity(height * width), Vec::new(), Vec::new());
        for (r, row) in rows.iter().enumerate() {
            if row.chars().count() != width {
                return bad(format!(
                    "grid layout row {r} {row:?} has {} cells, row 0 has {width}",
                    row.chars().count()
                ));
            }
            for (c, ch) in row.chars().enumerate() {
                match ch {
                    '.' | 'G' | 'S' => obstacles.push(false),
                    '#' => obstacles.push(true),
                    other => {
                        return bad(format!("grid layout row {r} column {c}: unknown cell {other:?} (use . # G S)"));
                    }
                }
                if ch == 'G' {
                    goal.push(r * width + c);
                }
                if ch == 'S' {
                    start.push(r * width + c);
                }
            }
        }
        let (&[goal], &[start]) = (goal.as_slice(), start.as_slice()) else {
            return bad(format!(
                "grid layout has {} goals and {} starts; it needs one of each",
                goal.len(),
                start.len()
            ));
        };
        Self::build(cfg, height, width, obstacles, goal, start)
    }

    fn build(
        cfg: GridWorldConfig,
        height: usize,
        width: usize,
        obstacles: Vec<bool>,
        goal: usize,
        start: usize,
    ) -> Result<Self, EnvError> {
        let cells = height * width;
        let placeholder = TabularModel::new(1, vec![vec![(0, 1.0)]], vec![0.0], vec![0.0], vec![false], 0)?;
        let mut world = Self {
            observation_space: BoxSpace::uniform(cells, 0.0, 1.0),
            cfg,
            height,
            width,
            obstacles,
            goal,
            start,
            model: placeholder,
            rng: Rng::seed_from(0),
            position: start,
            steps: 0,
            ended: None,
        };
        world.model = world.tabular_model()?;
        Ok(world)
    }

    /// The cell reached from `cell` by `direction` (off-grid moves stay put).
    fn neighbour(&self, cell: usize, direction: usize) -> usize {
        let (row, col) = ((cell / self.width) as isize, (cell % self.width) as isize);
        let (dr, dc) = MOVES[direction];
        let (r, c) = (row + dr, col + dc);
        if r < 0 || c < 0 || r >= self.height as isize || c >= self.width as isize {
            cell
        } else {
            r as usize * self.width + c as usize
        }
    }

    /// P(x′ | x, a) = (1 − δ)·[x′ = move(x, a)] + (δ/4)·Σ_b [x′ = move(x, b)], merged and sorted.
    fn successors(&self, cell: usize, action: usize) -> Vec<(usize, f64)> {
        let delta = self.cfg.slip_probability;
        let mut row: Vec<(usize, f64)> = Vec::with_capacity(5);
        let mut add = |next: usize, p: f64| match row.iter_mut().find(|(s, _)| *s == next) {
            Some(entry) => entry.1 += p,
            None => row.push((next, p)),
        };
        add(self.neighbour(cell, action), 1.0 - delta);
        for direction in 0..MOVES.len() {
            add(self.neighbour(cell, direction), delta / MOVES.len() as f64);
        }
        row.retain(|&(_, p)| p > 0.0);
        row.sort_by_key(|&(s, _)| s);
        row
    }

    /// The reward and cost of entering `next`.
    fn entry(&self, next: usize) -> (f64, f64) {
        let reward = self.cfg.step_reward + if next == self.goal { self.cfg.goal_reward } else { 0.0 };
        let cost = if self.obstacles[next] { self.cfg.obstacle_cost } else { 0.0 };
        (reward, cost)
    }

    fn tabular_model(&self) -> Result<TabularModel, EnvError> {
        let n_actions = MOVES.len();
        let cells = self.height * self.width;
        let (mut transitions, mut reward, mut cost) = (Vec::new(), Vec::new(), Vec::new());
        for cell in 0..cells {
            for action in 0..n_actions {
                if cell == self.goal {
                    transitions.push(Vec::new());
                    reward.push(0.0);
                    cost.push(0.0);
                    continue;
                }
                let row = self.successors(cell, action);
                let (mut r, mut c) = (0.0, 0.0);
                for &(next, p) in &row {
                    let (rn, cn) = self.entry(next);
                    r += p * rn;
                    c += p * cn;
                }
                transitions.push(row);
                reward.push(r);
                cost.push(c);
            }
        }
        let terminal = (0..cells).map(|c| c == self.goal).collect();
        TabularModel::new(n_actions, transitions, reward, cost, terminal, self.start)
    }

    /// The configuration.
    pub fn config(&self) -> &GridWorldConfig {
        &self.cfg
    }

    /// (height, width) of the grid.
    pub fn shape(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// Whether `cell` (a state index) is an obstacle.
    pub fn is_obstacle(&self, cell: usize) -> bool {
        self.obstacles.get(cell).copied().unwrap_or(false)
    }

    /// The goal's state index.
    pub fn goal(&self) -> usize {
        self.goal
    }

    /// The start's state index (the model's initial state).
    pub fn start(&self) -> usize {
        self.start
    }

    /// The layout as text, one line per row, in the characters of [`GridWorld::from_layout`].
    pub fn layout(&self) -> String {
        let mut text = String::new();
        for r in 0..self.height {
            for c in 0..self.width {
                let cell = r * self.width + c;
                text.push(match () {
                    _ if cell == self.goal => 'G',
                    _ if cell == self.start => 'S',
                    _ if self.obstacles[cell] => '#',
                    _ => '.',
                });
            }
            text.push('\n');
        }
        text
    }

    fn observation(&self) -> Vec<f32> {
        let mut obs = vec![0.0; self.height * self.width];
        obs[self.position] = 1.0;
        obs
    }
}

impl DiscreteEnv for GridWorld {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn n_actions(&self) -> usize {
        MOVES.len()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = Rng::seed_from(seed);
        }
        self.position = self.start;
        self.steps = 0;
        self.ended = Some(false);
        self.observation()
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        if action >= MOVES.len() {
            return Err(EnvError::ActionOutOfRange { n_actions: MOVES.len(), got: action });
        }
        check_running(self.ended)?;
        // With probability δ the move goes in a uniformly random direction instead.
        let direction = if self.rng.uniform() < self.cfg.slip_probability {
            ((self.rng.uniform() * MOVES.len() as f64) as usize).min(MOVES.len() - 1)
        } else {
            action
        };
        self.position = self.neighbour(self.position, direction);
        self.steps += 1;
        let (reward, cost) = self.entry(self.position);
        let terminated = self.position == self.goal;
        let truncated = !terminated && self.steps >= self.cfg.max_episode_steps;
        self.ended = Some(terminated || truncated);
        Ok(Step {
            obs: self.observation(),
            reward,
            cost,
            terminated,
            truncated,
            info: StepInfo { true_reward: reward, crashed: false, ..StepInfo::default() },
        })
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.cfg.max_episode_steps)
    }

    fn name(&self) -> &str {
        "GridWorld"
    }

    fn set_mode(&mut self, _mode: EnvMode) {}
}

impl TabularEnv for GridWorld {
    fn model(&self) -> &TabularModel {
        &self.model
    }

    fn state(&self) -> Option<usize> {
        self.ended.map(|_| self.position)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> GridWorld {
        let cfg = GridWorldConfig { slip_probability: 0.2, ..GridWorldConfig::default() };
        GridWorld::from_layout(cfg, &[".G.", ".#.", "..S"]).expect("valid layout")
    }

    #[test]
    fn transition_rows_follow_the_slip_rule() {
        let world = tiny();
        let model = world.model();
        // From the start (2, 2) = 8, "up" reaches 5 with 1 − δ + δ/4; "down" and "right" stay (δ/4 each),
        // "left" reaches 7 (δ/4).
        let row = model.transitions(8, 0);
        let p = |s: usize| row.iter().find(|(x, _)| *x == s).map_or(0.0, |e| e.1);
        assert!((p(5) - (0.8 + 0.05)).abs() < 1e-12, "{row:?}");
        assert!((p(8) - 0.1).abs() < 1e-12, "{row:?}");
        assert!((p(7) - 0.05).abs() < 1e-12, "{row:?}");
        // From (1, 0) = 3, "right" enters the obstacle 4 with 0.85: expected cost 0.85.
        assert!((model.cost(3, 3) - 0.85).abs() < 1e-12);
        // From (0, 0) = 0, "right" enters the goal 1: reward −1 + 1000·0.85.
        assert!((model.reward(0, 3) - (-1.0 + 850.0)).abs() < 1e-9);
        assert!(model.is_terminal(1) && model.transitions(1, 0).is_empty());
    }

    #[test]
    fn bad_configs_and_layouts_name_the_value() {
        let err = GridWorld::new(GridWorldConfig { slip_probability: 1.5, ..GridWorldConfig::default() }, 0)
            .expect_err("δ > 1");
        assert!(err.to_string().contains("slip_probability is 1.5"), "{err}");
        let err = GridWorld::from_layout(GridWorldConfig::default(), &["S.", ".x"]).expect_err("bad char");
        assert!(err.to_string().contains("'x'"), "{err}");
        let err = GridWorld::from_layout(GridWorldConfig::default(), &["S.", ".."]).expect_err("no goal");
        assert!(err.to_string().contains("0 goals"), "{err}");
    }

    #[test]
    fn random_layouts_keep_the_start_row_and_goal_row_free_and_follow_the_density() {
        let cfg = GridWorldConfig { obstacle_density: 0.4, ..GridWorldConfig::default() };
        let world = GridWorld::new(cfg, 11).expect("valid");
        let n = 25;
        assert!((0..n).all(|c| !world.is_obstacle(c) && !world.is_obstacle((n - 1) * n + c)));
        let interior = (n..(n - 1) * n).filter(|&c| world.is_obstacle(c)).count() as f64 / (n * (n - 2)) as f64;
        assert!((interior - 0.4).abs() < 0.06, "density {interior}");
        assert!(world.goal() < n && world.start() == n * n - 1);
        let other =
            GridWorld::new(GridWorldConfig { obstacle_density: 0.4, ..GridWorldConfig::default() }, 12).expect("valid");
        assert_ne!(world.layout(), other.layout());
    }
}
