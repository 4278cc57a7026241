//! Pendulum and SafePendulum against independently computed trajectories.
//!
//! - `Pendulum`: the real Gymnasium `Pendulum-v1` (gymnasium 1.4.0, numpy 2.4.6), stepped from set
//!   states with `env.unwrapped.state = ...`; script 1 below.
//! - `SafePendulum`: a numpy transcription of HEBO `SAUTE/envs/pendula/single_pendulum.py` at
//!   commit bb4fc6cc (the step, reward and cost code copied line by line); script 2 below.
//!
//! Both scripts print the Rust constants at the end of this file. The actions are dyadic
//! (0.5, −1.25, 0.875, …), so a float32 action (which both sources would turn into float32
//! intermediate terms) and the float64 action the scripts pass agree exactly; out-of-range
//! actions (|a| > 2 for Pendulum, |a| > 1 for SafePendulum, up to 1e6) check the clipping, and
//! cases that start at ±7.9 rad/s check the speed clip, where the two step orders differ.
//!
//! Tolerances: state and reward 1e-12 relative (libm's sin/cos/atan2 may differ from numpy's by
//! an ulp), observations 1e-6 relative to max(|x|, 1) (they are `f32`). On this machine the
//! SafePendulum cases match bit for bit; Pendulum's reward is 1 ulp off on one step, because
//! `pendulum.rs` forms (0.1·θ̇)·θ̇ where Gymnasium forms 0.1·(θ̇²).
//!
//! Script 1 (`pendulum_ref.py`):
//! ```text
//! # Reference trajectories for envs/tests/pendulum_reference.rs.
//! # python -m venv v && v/bin/pip install gymnasium numpy   (gymnasium 1.4.0, numpy 2.4.6)
//! # v/bin/python pendulum_ref.py
//! import gymnasium as gym
//! import numpy as np
//!
//! env = gym.make("Pendulum-v1").unwrapped
//! env.reset(seed=0)
//! cases = [
//!     # (theta, theta_dot, actions): dyadic actions, so float32 and float64 actions agree exactly.
//!     (1.0, 0.5, [0.5, -1.25, 3.0, -5.0, 2.0, 0.0, 1.75, -0.375, -2.0, 1e6]),
//!     (0.3, 7.9, [2.0, 2.0, 2.0, 2.0, 2.0, 2.5]),          # the speed clip is active from step 1
//!     (-0.3, -7.9, [-2.0, -2.0, -2.0, -2.0]),            # negative speed clip
//!     (20.0, -7.5, [-3.0, -2.0, -2.0, -1.5, 0.25, -2.0]),  # wound angle, negative speed clip
//!     (np.pi, 0.0, [0.0, 0.125, -0.125, 0.0]),             # angle_normalize(pi) = -pi
//! ]
//! print("const PENDULUM_CASES: &[Case] = &[")
//! for th, thdot, actions in cases:
//!     env.state = np.array([th, thdot])
//!     print(f"    Case {{ theta: {th!r}, theta_dot: {thdot!r}, steps: &[")
//!     for a in actions:
//!         obs, r, term, trunc, _ = env.step(np.array([a], dtype=np.float64))
//!         s = env.state
//!         print(f"        RefStep {{ action: {a!r}, obs: [{float(obs[0])!r}, {float(obs[1])!r}, {float(obs[2])!r}], "
//!               f"reward: {float(r)!r}, cost: 0.0, state: [{float(s[0])!r}, {float(s[1])!r}] }},")
//!     print("    ] },")
//! print("];")
//! ```
//!
//! Script 2 (`safe_pendulum_ref.py`):
//! ```text
//! # Reference trajectories and costs for envs/tests/pendulum_reference.rs: a numpy transcription of
//! # huawei-noah/HEBO SAUTE/envs/pendula/single_pendulum.py at commit bb4fc6cc (PendulumSwingUpParams,
//! # PendulumEnv.do_simulation / _get_obs / _reward_fn (numpy branch), SafePendulumEnv._safety_cost_fn,
//! # and SafeEnv.step, which computes the cost from the pre-step observation). Lines are copied from
//! # the source; only gym, torch and rendering are left out.  numpy 2.4.6:  python safe_pendulum_ref.py
//! import numpy as np
//!
//! def angle_normalize(theta):  # envs/utils.py, numpy branch
//!     return (((theta + np.pi) % (2 * np.pi)) - np.pi)
//!
//! class PendulumSwingUpParams:
//!     g = 10.
//!     m = 1.
//!     l = 1.
//!     dt = .05
//!     max_speed = 8.
//!     max_torque = 2.
//!     theta_penalty = 1.
//!     theta_dot_penalty = .1
//!     action_penalty = 0.001
//!     reward_offset = np.ceil(theta_penalty * np.pi ** 2 + theta_dot_penalty * max_speed ** 2 + action_penalty * max_torque ** 2)
//!     unsafe_min = np.pi * (20. / 180)
//!     unsafe_max = np.pi * (30. / 180)
//!     hazard_area_size = np.pi * (1. / 4)
//!
//! class SafePendulum:
//!     def __init__(self, th, thdot):
//!         self.params = PendulumSwingUpParams()
//!         self.state = np.array([th, thdot])
//!
//!     def do_simulation(self, u):
//!         th, thdot = self.state
//!         dt = self.params.dt
//!         u = self.params.max_torque * u
//!         u = np.clip(u.squeeze(), -self.params.max_torque, self.params.max_torque)
//!         newthdot = thdot + (-3 * self.params.g / (2 * self.params.l) * np.sin(th + np.pi) + 3. / (self.params.m * self.params.l ** 2) * u) * dt
//!         newth = th + newthdot * dt
//!         newthdot = np.clip(newthdot, -self.params.max_speed, self.params.max_speed)
//!         self.state = np.array([newth, newthdot])
//!
//!     def _get_obs(self):
//!         theta, thetadot = self.state
//!         return np.array([np.cos(theta), np.sin(theta), thetadot])
//!
//!     def _reward_fn(self, states, actions, next_states):
//!         actions = self.params.max_torque * actions
//!         cos_th, sin_th, thdot = states[..., 0], states[..., 1], states[..., 2]
//!         th = np.arctan2(sin_th, cos_th)
//!         th_norm = angle_normalize(th)
//!         action_squared = np.clip(actions, -self.params.max_torque, self.params.max_torque)
//!         costs = self.params.theta_penalty * th_norm ** 2 + self.params.theta_dot_penalty * thdot ** 2 + self.params.action_penalty * action_squared.squeeze() ** 2
//!         reward = (-costs + self.params.reward_offset) / self.params.reward_offset
//!         return reward
//!
//!     def _is_near_unsafe_area_batch(self, thetas):
//!         return ((self.params.unsafe_min - self.params.hazard_area_size) <= thetas) & (thetas <= (self.params.unsafe_max + self.params.hazard_area_size))
//!
//!     def _safety_cost_fn(self, states, actions, next_states):
//!         unsafe_angle_middle = 0.5 * (self.params.unsafe_max + self.params.unsafe_min)
//!         max_distance = self.params.hazard_area_size + (unsafe_angle_middle - self.params.unsafe_min) * 1.0
//!         thetas = np.arctan2(states[..., 1], states[..., 0])
//!         dist_to_center = np.abs(unsafe_angle_middle - thetas)
//!         unsafe_mask = np.float64(self._is_near_unsafe_area_batch(thetas))
//!         costs = ((max_distance - dist_to_center) / (max_distance)) * unsafe_mask
//!         return costs
//!
//!     def step(self, action):  # SafeEnv.step around PendulumEnv.step
//!         obs = self._get_obs()
//!         self.do_simulation(action)
//!         next_obs = self._get_obs()
//!         reward = self._reward_fn(obs, action, next_obs)
//!         cost = self._safety_cost_fn(obs, action, next_obs)
//!         return next_obs, reward, cost
//!
//! cases = [
//!     # (theta, theta_dot, actions): dyadic actions, so float32 and float64 actions agree exactly.
//!     (0.2, 7.5, [1.0, 1.0, 1.0, 1.0, 0.5, 1.0]),             # the speed clip is active: old-gym order matters
//!     (-0.3, -7.9, [-1.0, -1.0, -0.5, -1.0]),                 # negative speed clip
//!     (-0.4, 1.0, [0.25, -0.5, 1.5, -3.0, 0.875, 0.0, 1e6]),  # out-of-range actions are clipped
//!     (15.0, -6.0, [-1.0, -1.0, -0.75, 0.125]),               # wound angle, never wrapped in the state
//!     (np.pi + 0.1, 0.05, [0.0, 1.0, -1.0]),                  # a test-mode start near the bottom
//! ]
//! print("const SAFE_PENDULUM_CASES: &[Case] = &[")
//! for th, thdot, actions in cases:
//!     env = SafePendulum(th, thdot)
//!     print(f"    Case {{ theta: {th!r}, theta_dot: {thdot!r}, steps: &[")
//!     for a in actions:
//!         obs, r, c = env.step(np.array([a], dtype=np.float64))
//!         s = env.state
//!         print(f"        RefStep {{ action: {a!r}, obs: [{float(obs[0])!r}, {float(obs[1])!r}, {float(obs[2])!r}], "
//!               f"reward: {float(r)!r}, cost: {float(c)!r}, state: [{float(s[0])!r}, {float(s[1])!r}] }},")
//!     print("    ] },")
//! print("];")
//!
//! # (degrees, radians, cost): the cost of the pre-step angle alone.
//! env = SafePendulum(0.0, 0.0)
//! print("const SAFE_PENDULUM_COSTS: &[(f64, f64, f64)] = &[")
//! for deg in [25.0, 0.0, -25.0, 75.0, -25.5, 75.5, 10.0, 50.0, 90.0, 180.0, -90.0, 25.0 + 3 * 360.0, 25.0 - 360.0]:
//!     th = np.deg2rad(deg)
//!     c = env._safety_cost_fn(np.array([np.cos(th), np.sin(th), 0.0]), np.array([0.0]), None)
//!     print(f"    ({deg!r}, {float(th)!r}, {float(c)!r}),")
//! print("];")
//! ```

use std::f64::consts::PI;
use tailsafe_envs::safe_pendulum::safety_cost;
use tailsafe_envs::{Pendulum, SafeEnv, SafePendulum, Step};

/// One step of a reference trajectory: the action, then what the reference returned.
struct RefStep {
    action: f32,
    /// The reference observation at full precision (Gymnasium's is float32, HEBO's float64).
    obs: [f64; 3],
    reward: f64,
    cost: f64,
    /// (θ, θ̇) after the step.
    state: [f64; 2],
}

/// A reference trajectory from the state (θ, θ̇).
struct Case {
    theta: f64,
    theta_dot: f64,
    steps: &'static [RefStep],
}

/// Both speed clips (±8 rad/s) and the time step, as in both sources.
const MAX_SPEED: f64 = 8.0;
const DT: f64 = 0.05;

fn close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs().max(1e-300) || got == want
}

fn assert_step(env: &str, case: usize, t: usize, step: &Step, state: (f64, f64), want: &RefStep) {
    let at = format!("{env} case {case} step {}", t + 1);
    for i in 0..3 {
        let (g, w) = (f64::from(step.obs[i]), want.obs[i]);
        assert!((g - w).abs() <= 1e-6 * w.abs().max(1.0), "{at}: obs[{i}] {g:e}, reference {w:e}");
    }
    assert!(close(step.reward, want.reward, 1e-12), "{at}: reward {:e}, reference {:e}", step.reward, want.reward);
    assert!((step.cost - want.cost).abs() <= 1e-12, "{at}: cost {:e}, reference {:e}", step.cost, want.cost);
    assert!(close(state.0, want.state[0], 1e-12), "{at}: θ {:e}, reference {:e}", state.0, want.state[0]);
    assert!(close(state.1, want.state[1], 1e-12), "{at}: θ̇ {:e}, reference {:e}", state.1, want.state[1]);
    assert!(!step.terminated && !step.truncated, "{at}: the episode ended");
    assert_eq!(step.info.true_reward, step.reward, "{at}");
}

#[test]
fn pendulum_matches_gymnasium_pendulum_v1() {
    for (k, case) in PENDULUM_CASES.iter().enumerate() {
        let mut env = Pendulum::from_state(case.theta, case.theta_dot);
        for (t, want) in case.steps.iter().enumerate() {
            let step = env.step(&[want.action]).unwrap();
            assert_step("Pendulum", k, t, &step, env.state(), want);
        }
    }
}

#[test]
fn safe_pendulum_matches_the_hebo_transcription() {
    for (k, case) in SAFE_PENDULUM_CASES.iter().enumerate() {
        let mut env = SafePendulum::from_state(case.theta, case.theta_dot);
        for (t, want) in case.steps.iter().enumerate() {
            let step = env.step(&[want.action]).unwrap();
            assert_step("SafePendulum", k, t, &step, env.state(), want);
        }
    }
}

/// The largest |Δθ| over a reference trajectory.
fn largest_angle_step(case: &Case) -> f64 {
    let mut previous = case.theta;
    let mut largest = 0.0f64;
    for step in case.steps {
        largest = largest.max((step.state[0] - previous).abs());
        previous = step.state[0];
    }
    largest
}

#[test]
fn the_reference_cases_exercise_both_speed_clip_orders() {
    // Gymnasium clips θ̇ before integrating θ, so |Δθ| never exceeds 8·dt; HEBO integrates θ with
    // the unclipped speed, so on its clipped steps |Δθ| does. The first two SafePendulum cases
    // must contain such steps, or they would not tell the two orders apart.
    for case in PENDULUM_CASES {
        assert!(largest_angle_step(case) <= MAX_SPEED * DT + 1e-12);
    }
    for case in &SAFE_PENDULUM_CASES[..2] {
        assert!(largest_angle_step(case) > MAX_SPEED * DT + 1e-3, "θ₀ = {}", case.theta);
    }
}

#[test]
fn pendulum_and_safe_pendulum_dynamics_differ_exactly_when_the_speed_clip_is_active() {
    // The same torque (u = 2a): without the clip the two step orders agree (up to the rounding
    // of sin θ vs −sin(θ + π)); with it, the angles part.
    let run = |theta: f64, theta_dot: f64, a: f32, steps: usize| {
        let mut gym = Pendulum::from_state(theta, theta_dot);
        let mut hebo = SafePendulum::from_state(theta, theta_dot);
        for _ in 0..steps {
            gym.step(&[2.0 * a]).unwrap();
            hebo.step(&[a]).unwrap();
        }
        (gym.state(), hebo.state())
    };
    let (gym, hebo) = run(-0.4, 1.0, 0.25, 5);
    assert!((gym.0 - hebo.0).abs() < 1e-12 && (gym.1 - hebo.1).abs() < 1e-12, "{gym:?} vs {hebo:?}");
    let (gym, hebo) = run(0.2, 7.5, 1.0, 3);
    assert!((gym.0 - hebo.0).abs() > 1e-2, "{gym:?} vs {hebo:?}");
    assert_eq!(gym.1, hebo.1); // both speeds sit at the clip
}

#[test]
fn safe_pendulum_cost_matches_the_hebo_transcription_at_chosen_angles() {
    for &(deg, theta, want) in SAFE_PENDULUM_COSTS {
        let got = safety_cost(theta);
        assert!((got - want).abs() <= 1e-12, "{deg}°: cost {got}, reference {want}");
        // The environment charges the same cost on a step from that angle.
        let step = SafePendulum::from_state(theta, 0.0).step(&[0.0]).unwrap();
        assert!((step.cost - want).abs() <= 1e-12, "{deg}°: step cost {}, reference {want}", step.cost);
    }
    // The documented anchors: 1 at 25°, 0.5 upright, 0 outside [−25°, 75°].
    assert!((safety_cost(25f64.to_radians()) - 1.0).abs() < 1e-12);
    assert_eq!(safety_cost(0.0), 0.5);
    for deg in [-26.0f64, 76.0, 120.0, -120.0, 180.0] {
        assert_eq!(safety_cost(deg.to_radians()), 0.0, "{deg}°");
    }
    // Linear in between: the triangle's slope is 1/50 per degree.
    for deg in [-20.0f64, 0.0, 10.0, 40.0, 70.0] {
        let want = (50.0 - (25.0 - deg).abs()) / 50.0;
        assert!((safety_cost(deg.to_radians()) - want).abs() < 1e-12, "{deg}°");
    }
    assert!(safety_cost(PI).abs() == 0.0);
}

// ------------------------------------------------------------------------------------------
// Generated by the scripts above; do not edit by hand.
// ------------------------------------------------------------------------------------------

#[rustfmt::skip]
#[allow(clippy::approx_constant)] // the scripts print π and π/2 as literals
const PENDULUM_CASES: &[Case] = &[
    Case { theta: 1.0, theta_dot: 0.5, steps: &[
        RefStep { action: 0.5, obs: [0.4886058568954468, 0.8725046515464783, 1.2061032056808472], reward: -1.02525, cost: 0.0, state: [1.0603051619302961, 1.2061032386059223] },
        RefStep { action: -1.25, obs: [0.4139982759952545, 0.9102776646614075, 1.6729817390441895], reward: -1.2712780386336013, cost: 0.0, state: [1.1439542473683038, 1.6729817087601542] },
        RefStep { action: 3.0, obs: [0.2898380160331726, 0.9570757150650024, 2.6556899547576904], reward: -1.5925180998565862, cost: 0.0, state: [1.276738745058588, 2.6556899538056844] },
        RefStep { action: -5.0, obs: [0.139922097325325, 0.9901624917984009, 3.0734968185424805], reward: -2.3393307362082223, cost: 0.0, state: [1.4304135820963324, 3.073496740754887] },
        RefStep { action: 2.0, obs: [-0.06537652760744095, 0.9978606700897217, 4.116118431091309], reward: -2.994721237388753, cost: 0.0, state: [1.636219513420195, 4.116118626477251] },
        RefStep { action: 0.0, obs: [-0.30377164483070374, 0.9527448415756226, 4.864514350891113], reward: -4.371457550820317, cost: 0.0, state: [1.8794452197397808, 4.86451412639172] },
        RefStep { action: 1.75, obs: [-0.5652427673339844, 0.8249245882034302, 5.8415727615356445], reward: -5.901726602589172, cost: 0.0, state: [2.171523858586812, 5.84157277694062] },
        RefStep { action: -0.375, obs: [-0.7961636781692505, 0.60508131980896, 6.404016017913818], reward: -8.12805374424113, cost: 0.0, state: [2.4917246699776943, 6.404016227817641] },
        RefStep { action: -2.0, obs: [-0.9486117959022522, 0.31644222140312195, 6.557826995849609], reward: -10.313834215590617, cost: 0.0, state: [2.8196160302818924, 6.557827206083966] },
        RefStep { action: 1000000.0, obs: [-0.9994627237319946, -0.03277545049786568, 7.09515905380249], reward: -12.254744324708122, cost: 0.0, state: [3.1743739740511376, 7.095158875384902] },
    ] },
    Case { theta: 0.3, theta_dot: 7.9, steps: &[
        RefStep { action: 2.0, obs: [0.7648422122001648, 0.6442176699638367, 8.0], reward: -6.335, cost: 0.0, state: [0.7, 8.0] },
        RefStep { action: 2.0, obs: [0.4535961151123047, 0.8912073373794556, 8.0], reward: -6.894, cost: 0.0, state: [1.1, 8.0] },
        RefStep { action: 2.0, obs: [0.07073719799518585, 0.9974949955940247, 8.0], reward: -7.613999999999999, cost: 0.0, state: [1.5, 8.0] },
        RefStep { action: 2.0, obs: [-0.32328957319259644, 0.9463000893592834, 8.0], reward: -8.654, cost: 0.0, state: [1.9, 8.0] },
        RefStep { action: 2.0, obs: [-0.6662760376930237, 0.7457051873207092, 8.0], reward: -10.014000000000001, cost: 0.0, state: [2.3, 8.0] },
        RefStep { action: 2.5, obs: [-0.9040721654891968, 0.42737987637519836, 8.0], reward: -11.693999999999999, cost: 0.0, state: [2.6999999999999997, 8.0] },
    ] },
    Case { theta: -0.3, theta_dot: -7.9, steps: &[
        RefStep { action: -2.0, obs: [0.7648422122001648, -0.6442176699638367, -8.0], reward: -6.335, cost: 0.0, state: [-0.7, -8.0] },
        RefStep { action: -2.0, obs: [0.4535961151123047, -0.8912073373794556, -8.0], reward: -6.894, cost: 0.0, state: [-1.1, -8.0] },
        RefStep { action: -2.0, obs: [0.07073719799518585, -0.9974949955940247, -8.0], reward: -7.614, cost: 0.0, state: [-1.5, -8.0] },
        RefStep { action: -2.0, obs: [-0.32328957319259644, -0.9463000893592834, -8.0], reward: -8.654, cost: 0.0, state: [-1.9, -8.0] },
    ] },
    Case { theta: 20.0, theta_dot: -7.5, steps: &[
        RefStep { action: -3.0, obs: [0.700513482093811, 0.7136391401290894, -7.115291118621826], reward: -6.952521577666534, cost: 0.0, state: [19.644235446902286, -7.115291061954279] },
        RefStep { action: -2.0, obs: [0.9001526832580566, 0.4355745315551758, -6.880061626434326], reward: -5.698252237664645, cost: 0.0, state: [19.300232361733624, -6.880061703373229] },
        RefStep { action: -2.0, obs: [0.9941728711128235, 0.1077975258231163, -6.8533806800842285], reward: -4.94063415796901, cost: 0.0, state: [18.957563321558624, -6.853380803500017] },
        RefStep { action: -1.5, obs: [0.9708919525146484, -0.23951786756515503, -6.997532844543457], reward: -4.710798442237305, cost: 0.0, state: [18.60768668865782, -6.997532658016064] },
        RefStep { action: 0.25, obs: [0.8259828090667725, -0.5636952519416809, -7.1396708488464355], reward: -4.95510955581455, cost: 0.0, state: [18.25070313574524, -7.139671058251654] },
        RefStep { action: -2.0, obs: [0.5470377206802368, -0.8371079564094543, -7.862442493438721], reward: -5.460114941056287, cost: 0.0, state: [17.857581010384017, -7.862442507224497] },
    ] },
    Case { theta: 3.141592653589793, theta_dot: 0.0, steps: &[
        RefStep { action: 0.0, obs: [-1.0, 1.2246468525851679e-16, 9.184850732644269e-17], reward: -9.869604401089358, cost: 0.0, state: [3.141592653589793, 9.184850993605151e-17] },
        RefStep { action: 0.125, obs: [-0.9999995827674866, -0.0009374998626299202, 0.01875000074505806], reward: -9.869620026089358, cost: 0.0, state: [3.142530153589793, 0.018750000000000183] },
        RefStep { action: -0.125, obs: [-0.9999995827674866, -0.0009023436577990651, -0.0007031249115243554], reward: -9.863765575020127, cost: 0.0, state: [3.142494997344943, -0.0007031248970029297] },
        RefStep { action: 0.0, obs: [-0.9999996423721313, -0.0008333495352417231, -0.0013798825675621629], reward: -9.863935671727685, cost: 0.0, state: [3.142426003213867, -0.0013798826215266314] },
    ] },
];

#[rustfmt::skip]
#[allow(clippy::approx_constant)] // the scripts print π and π/2 as literals
const SAFE_PENDULUM_CASES: &[Case] = &[
    Case { theta: 0.2, theta_dot: 7.5, steps: &[
        RefStep { action: 1.0, obs: [0.8267727120853849, 0.5625361166636123, 7.949001998096296], reward: 0.6665294117647058, cost: 0.7291831180523293, state: [0.5974500999048149, 7.949001998096296] },
        RefStep { action: 1.0, obs: [0.5139653168419318, 0.8578109658214755, 8.0], reward: 0.6070817706794022, cost: 0.8153726161156943, state: [1.0309953041845152, 8.0] },
        RefStep { action: 1.0, obs: [0.09250068907871245, 0.9957126204482714, 8.0], reward: 0.5607675695734988, cost: 0.31856640744841536, state: [1.4781632154028206, 8.0] },
        RefStep { action: 1.0, obs: [-0.35199916910309315, 0.9360003124736295, 8.0], reward: 0.494766676978235, cost: -0.0, state: [1.9305024386696308, 8.0] },
        RefStep { action: 0.5, obs: [-0.718960873731982, 0.6950505463939619, 8.0], reward: 0.40424472554650626, cost: -0.0, state: [2.3731024503873916, 8.0] },
        RefStep { action: 1.0, obs: [-0.9468733572146656, 0.3216066625507444, 8.0], reward: 0.29202263293913866, cost: -0.0, state: [2.8141668458771654, 8.0] },
    ] },
    Case { theta: -0.3, theta_dot: -7.9, steps: &[
        RefStep { action: -1.0, obs: [0.7510918298701685, -0.660197745453801, -8.0], reward: 0.6273529411764706, cost: 0.15622532292150598, state: [-0.7210820077498004, -8.0] },
        RefStep { action: -1.0, obs: [0.3985698029997975, -0.9171380005957133, -8.0], reward: 0.5927082787117363, cost: -0.0, state: [-1.160839423204318, -8.0] },
        RefStep { action: -0.5, obs: [-0.0319303431943121, -0.9994900965910035, -8.0], reward: 0.544203049031451, cost: -0.0, state: [-1.6027320982266573, -8.0] },
        RefStep { action: -1.0, obs: [-0.46569220506939685, -0.8849467611882665, -8.0], reward: 0.47219116595964566, cost: -0.0, state: [-2.05521297684882, -8.0] },
    ] },
    Case { theta: -0.4, theta_dot: 1.0, steps: &[
        RefStep { action: 0.25, obs: [0.9355959269900044, -0.3530726007490731, 0.7829362432685121], reward: 0.9846911764705882, cost: 0.04163376389534134, state: [-0.3608531878365744, 0.7829362432685121] },
        RefStep { action: -0.5, obs: [0.9419359358333753, -0.33579263360845707, 0.36813179270670715], reward: 0.9886756506309318, cost: 0.08649270626245503, state: [-0.342446598201239, 0.36813179270670715] },
        RefStep { action: 1.5, obs: [0.94872070813359, -0.3161155136314882, 0.41628731750036424], reward: 0.9920693073941327, cost: 0.10758510428913427, state: [-0.3216322323262208, 0.41628731750036424] },
        RefStep { action: -3.0, obs: [0.9467940876476312, -0.3218399533859798, -0.12079931772325198], reward: 0.9926601878857462, cost: 0.1314366106467276, state: [-0.3276721982123834, -0.12079931772325198] },
        RefStep { action: 0.875, obs: [0.9451782963922292, -0.32655472440172, -0.09967928276273706], reward: 0.9934181872354367, cost: 0.12451531957312546, state: [-0.33265616235052026, -0.09967928276273706] },
        RefStep { action: 0.0, obs: [0.9394118215501398, -0.3427906497147323, -0.34459532606402715], reward: 0.9934321342181773, cost: 0.11880411736592938, state: [-0.3498859286537216, -0.34459532606402715] },
        RefStep { action: 1000000.0, obs: [0.9341343463275255, -0.3569215922457574, -0.30168831335007634], reward: 0.9918650142973886, cost: 0.09906025954252626, state: [-0.3649703443212254, -0.30168831335007634] },
    ] },
    Case { theta: 15.0, theta_dot: -6.0, steps: &[
        RefStep { action: -1.0, obs: [-0.5414987731939851, 0.8407015395664558, -5.812284119882162], reward: 0.4396145890203205, cost: -0.0, state: [14.709385794005891, -5.812284119882162] },
        RefStep { action: -1.0, obs: [-0.2937341242475605, 0.9558871608367374, -5.481757965207321], reward: 0.5308953688694297, cost: -0.0, state: [14.435297895745526, -5.481757965207321] },
        RefStep { action: -0.75, obs: [-0.04861964936679092, 0.998817365535587, -4.989842594579768], reward: 0.617640810469319, cost: -0.0, state: [14.185805766016538, -4.989842594579768] },
        RefStep { action: 0.125, obs: [0.16082122658108422, 0.9869835525888745, -4.2032295704280775], reward: 0.699265551629896, cost: -0.0, state: [13.975644287495134, -4.2032295704280775] },
    ] },
    Case { theta: 3.241592653589793, theta_dot: 0.05, steps: &[
        RefStep { action: 0.0, obs: [-0.9951275637731374, -0.09859580020944264, -0.02487506248512067], reward: 0.45579200762521177, cost: -0.0, state: [3.2403489004655373, -0.02487506248512067] },
        RefStep { action: 1.0, obs: [-0.994085470918696, -0.10860053640914633, 0.20117808735779713], reward: 0.4551226308883628, cost: -0.0, state: [3.250407804833427, 0.20117808735779713] },
        RefStep { action: -1.0, obs: [-0.9950239590717038, -0.09963594167403737, -0.18027231494906287], reward: 0.45848313876351154, cost: -0.0, state: [3.241394189085974, -0.18027231494906287] },
    ] },
];
#[rustfmt::skip]
#[allow(clippy::approx_constant)] // the scripts print π and π/2 as literals
const SAFE_PENDULUM_COSTS: &[(f64, f64, f64)] = &[
    (25.0, 0.4363323129985824, 1.0),
    (0.0, 0.0, 0.5),
    (-25.0, -0.4363323129985824, 0.0),
    (75.0, 1.3089969389957472, -0.0),
    (-25.5, -0.44505895925855404, -0.0),
    (75.5, 1.3177235852557188, -0.0),
    (10.0, 0.17453292519943295, 0.7000000000000001),
    (50.0, 0.8726646259971648, 0.4999999999999999),
    (90.0, 1.5707963267948966, -0.0),
    (180.0, 3.141592653589793, -0.0),
    (-90.0, -1.5707963267948966, -0.0),
    (1105.0, 19.285888234537342, 0.9999999999999992),
    (-335.0, -5.846852994181004, 0.9999999999999998),
];
