#![cfg(feature = "training")]
//! Property tests (issue 13): random and mutated inputs to the configuration parser, the
//! `run.json` reader and the checkpoint loader never panic, hang or allocate without bound;
//! they are accepted or refused with an error. The case counts are small so that `.ci/run`
//! stays fast (see [`CASES`]); raise `PROPTEST_CASES` locally for a longer search.

use proptest::prelude::*;
use proptest::test_runner::Config;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use tailsafe::config::RunConfig;
use tailsafe::env::EnvId;
use tailsafe::run::{Algorithm, RunSpec};

/// Cases per property in CI (four properties: 4 × 96 cases, plus 96 over the checkpoint
/// loader).
const CASES: u32 = 96;

fn config() -> Config {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(CASES);
    Config { cases, failure_persistence: None, ..Config::default() }
}

/// Everything a parsed configuration is used for before a learner is built: it must give a
/// value or an error, never a panic. (Learners are not built: a valid hidden width may still
/// ask for gigabytes, which the memory estimate allows up to the machine's memory.)
fn use_config(cfg: RunConfig, env: EnvId) {
    for algorithm in Algorithm::ALL {
        let mut spec = RunSpec::new(algorithm, env, 0);
        spec.config = cfg.clone();
        let _ = spec.cost_limit();
        let _ = spec.train_config().validate();
        if algorithm == Algorithm::Cpo {
            let _ = spec.cpo_config();
        } else {
            let _ = spec.sac_config();
        }
        if algorithm == Algorithm::SauteSac {
            let _ = spec.saute_config();
        }
        let _ = spec.make_env().map(|mut e| e.reset(Some(0)));
    }
}

/// A TOML value of any kind, with the extremes a hostile user would try.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        prop_oneof![Just(0i64), Just(1), Just(-1), Just(i64::MAX), Just(1_000_000_000_000), Just(1 << 53)]
            .prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        prop_oneof![Just("inf"), Just("-inf"), Just("nan"), Just("1e308"), Just("-0.0"), Just("1e-320")]
            .prop_map(String::from),
        proptest::collection::vec(prop_oneof![Just(0u64), Just(1), Just(64), Just(1 << 40), any::<u64>()], 0..4)
            .prop_map(|v| format!("{v:?}")),
        "[a-z]{0,8}".prop_map(|s| format!("{s:?}")),
        any::<bool>().prop_map(|b| b.to_string()),
        Just("{ kind = \"cvar\", alpha = 0.1 }".to_string()),
        Just("{}".to_string()),
    ]
}

const SECTIONS: [(&str, &[&str]); 8] = [
    (
        "sac",
        &[
            "hidden",
            "batch_size",
            "buffer_size",
            "learning_starts",
            "train_every",
            "gradient_steps",
            "threads",
            "gamma",
            "tau",
            "actor_lr",
            "critic_lr",
            "bogus",
        ],
    ),
    ("sac.constraint", &["risk", "cost_limit", "hidden", "damping", "critic"]),
    ("train", &["total_steps", "eval_every", "checkpoint_every", "seed", "progress_bar"]),
    ("train.eval", &["episodes", "seed", "deterministic"]),
    ("train.eval.tail", &["bootstrap_resamples", "confidence", "limit", "cost_bound", "seed"]),
    (
        "drone",
        &["physics_substeps", "mass", "control_frequency", "max_episode_steps", "max_tilt", "init_z", "cost_limit"],
    ),
    ("cpo", &["hidden", "steps_per_epoch", "target_kl", "vf_iters", "cost_limit", "target_kll"]),
    ("env.drone.sac", &["hidden", "batch_size"]),
];

/// A configuration file of known sections and keys (and a few unknown ones) with values of
/// any type and size.
fn toml_file() -> impl Strategy<Value = String> {
    proptest::collection::vec((0..SECTIONS.len(), any::<prop::sample::Index>(), toml_value()), 0..8).prop_map(
        |entries| {
            let mut text = String::new();
            for (s, key, value) in entries {
                let (section, keys) = SECTIONS[s];
                text.push_str(&format!("[{section}]\n{} = {value}\n", key.get(keys)));
            }
            text
        },
    )
}

fn envs() -> impl Strategy<Value = EnvId> {
    prop::sample::select(EnvId::ALL.to_vec())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn the_config_parser_never_panics_on_any_text(text in "\\PC{0,300}", env in envs()) {
        if let Ok(cfg) = RunConfig::from_toml_str(&text, Some(env)) {
            use_config(cfg, env);
        }
    }

    #[test]
    fn the_config_parser_never_panics_on_known_keys_with_any_values(text in toml_file(), env in envs()) {
        if let Ok(cfg) = RunConfig::from_toml_str(&text, Some(env)) {
            use_config(cfg, env);
        }
    }

    #[test]
    fn the_run_json_reader_never_panics_on_mutated_files(
        algorithm in prop::sample::select(Algorithm::ALL.to_vec()),
        env in envs(),
        mutation in json_mutation(),
    ) {
        let spec = RunSpec::new(algorithm, env, 3);
        let mut json: serde_json::Value = serde_json::to_value(&spec).expect("json");
        let bytes = mutation.apply(&mut json);
        let dir = case_dir("runjson");
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("run.json"), bytes).expect("write");
        if let Ok(spec) = RunSpec::load(&dir) {
            use_config(spec.config.clone(), spec.env);
            let _ = spec.sac_config();
            let _ = spec.make_env();
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_checkpoint_loader_never_panics_on_mutated_checkpoints(mutation in checkpoint_mutation()) {
        let (base, spec) = base_run();
        let dir = case_dir("ckpt");
        copy_dir(base, &dir);
        mutation.apply(&dir.join("checkpoint"));
        let _ = spec.load_learner(&dir);
        if let Ok(mut trainer) = spec.resume(&dir, Some(BASE_STEPS + 20)) {
            // A checkpoint that loads must also train on (or stop with an error).
            let _ = trainer.run();
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// A fresh scratch folder per case.
fn case_dir(kind: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("properties-{kind}-{n}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("dir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).expect("copy");
        }
    }
}

/// A value a mutation writes into a JSON leaf.
fn json_leaf() -> impl Strategy<Value = serde_json::Value> {
    prop_oneof![
        any::<u64>().prop_map(serde_json::Value::from),
        any::<i64>().prop_map(serde_json::Value::from),
        prop_oneof![Just(u64::MAX), Just(u64::MAX - 1), Just(0), Just(1 << 53), Just(i64::MAX as u64)]
            .prop_map(serde_json::Value::from),
        any::<f64>().prop_map(serde_json::Value::from),
        Just(serde_json::Value::Null),
        Just(serde_json::json!([0, 0, 0, 0])),
        Just(serde_json::json!("sac")),
        Just(serde_json::json!({})),
        Just(serde_json::json!(-1)),
    ]
}

/// How a JSON document is damaged: a leaf replaced, a field added, bytes flipped, the end cut.
#[derive(Clone, Debug)]
enum JsonMutation {
    Leaf(prop::sample::Index, serde_json::Value),
    Field(String, serde_json::Value),
    Flip(prop::sample::Index, u8),
    Truncate(prop::sample::Index),
}

fn json_mutation() -> impl Strategy<Value = JsonMutation> {
    prop_oneof![
        3 => (any::<prop::sample::Index>(), json_leaf()).prop_map(|(i, v)| JsonMutation::Leaf(i, v)),
        1 => ("[a-z_]{1,10}", json_leaf()).prop_map(|(k, v)| JsonMutation::Field(k, v)),
        2 => (any::<prop::sample::Index>(), 1u8..).prop_map(|(i, x)| JsonMutation::Flip(i, x)),
        1 => any::<prop::sample::Index>().prop_map(JsonMutation::Truncate),
    ]
}

/// Pointers to every leaf of `v`.
fn leaves(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| leaves(x, format!("{at}/{k}"), out)),
        serde_json::Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| leaves(x, format!("{at}/{i}"), out)),
        _ => out.push(at),
    }
}

impl JsonMutation {
    /// Damage `json` and return its bytes.
    fn apply(&self, json: &mut serde_json::Value) -> Vec<u8> {
        match self {
            JsonMutation::Leaf(i, value) => {
                let mut all = Vec::new();
                leaves(json, String::new(), &mut all);
                if !all.is_empty()
                    && let Some(leaf) = json.pointer_mut(&all[i.index(all.len())])
                {
                    *leaf = value.clone();
                }
                serde_json::to_vec_pretty(json).expect("json")
            }
            JsonMutation::Field(key, value) => {
                if let Some(m) = json.as_object_mut() {
                    m.insert(key.clone(), value.clone());
                }
                serde_json::to_vec_pretty(json).expect("json")
            }
            JsonMutation::Flip(i, x) => {
                let mut bytes = serde_json::to_vec_pretty(json).expect("json");
                let k = i.index(bytes.len());
                bytes[k] ^= x;
                bytes
            }
            JsonMutation::Truncate(i) => {
                let mut bytes = serde_json::to_vec_pretty(json).expect("json");
                bytes.truncate(i.index(bytes.len()));
                bytes
            }
        }
    }
}

/// How a checkpoint is damaged; `rehash` makes the sidecar's hashes agree again, as a careful
/// editor would, so the damage reaches the checks behind them.
#[derive(Clone, Debug)]
enum CheckpointMutation {
    Sidecar { mutation: JsonMutation, rehash: bool },
    Weights { at: prop::sample::Index, xor: u8, truncate: bool, rehash: bool },
    Latest(JsonMutation),
}

fn checkpoint_mutation() -> impl Strategy<Value = CheckpointMutation> {
    prop_oneof![
        4 => (json_mutation(), any::<bool>()).prop_map(|(mutation, rehash)| CheckpointMutation::Sidecar { mutation, rehash }),
        3 => (any::<prop::sample::Index>(), 1u8.., any::<bool>(), any::<bool>())
            .prop_map(|(at, xor, truncate, rehash)| CheckpointMutation::Weights { at, xor, truncate, rehash }),
        1 => json_mutation().prop_map(CheckpointMutation::Latest),
    ]
}

fn fnv(bytes: &[u8]) -> String {
    format!("{:016x}", tailsafe::checkpoint::fnv1a64(bytes))
}

impl CheckpointMutation {
    fn apply(&self, ckpt: &Path) {
        let latest_path = ckpt.join("latest.json");
        let latest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&latest_path).expect("latest")).expect("json");
        let sidecar_path = ckpt.join(latest["sidecar"].as_str().expect("name"));
        let mut sidecar: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&sidecar_path).expect("sidecar")).expect("json");
        let weights_path = ckpt.join(sidecar["weights_file"].as_str().expect("weights"));
        match self {
            CheckpointMutation::Sidecar { mutation, rehash } => {
                let mut bytes = mutation.apply(&mut sidecar);
                if *rehash && let Ok(mut side) = serde_json::from_slice::<serde_json::Value>(&bytes) {
                    if let Some(state) = side.get("state") {
                        let hash = fnv(&serde_json::to_vec(state).expect("json"));
                        side["state_hash"] = hash.into();
                    }
                    bytes = serde_json::to_vec_pretty(&side).expect("json");
                }
                std::fs::write(&sidecar_path, bytes).expect("write");
            }
            CheckpointMutation::Weights { at, xor, truncate, rehash } => {
                let mut bytes = std::fs::read(&weights_path).expect("weights");
                let k = at.index(bytes.len());
                if *truncate {
                    bytes.truncate(k);
                } else {
                    bytes[k] ^= xor;
                }
                std::fs::write(&weights_path, &bytes).expect("write");
                if *rehash {
                    sidecar["weights_bytes"] = bytes.len().into();
                    sidecar["weights_hash"] = fnv(&bytes).into();
                    std::fs::write(&sidecar_path, serde_json::to_vec_pretty(&sidecar).expect("json")).expect("write");
                }
            }
            CheckpointMutation::Latest(mutation) => {
                let mut latest = latest;
                std::fs::write(&latest_path, mutation.apply(&mut latest)).expect("write");
            }
        }
    }
}

/// The steps of the base run whose checkpoint the loader property mutates.
const BASE_STEPS: u64 = 250;

/// A small real run (SAC-Lagrangian on SafePendulum, stopped mid-episode) with its final
/// checkpoint, made once.
fn base_run() -> &'static (PathBuf, RunSpec) {
    static BASE: OnceLock<(PathBuf, RunSpec)> = OnceLock::new();
    BASE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("properties-base");
        let _ = std::fs::remove_dir_all(&dir);
        let mut spec = RunSpec::new(Algorithm::SacLag, EnvId::SafePendulum, 1);
        spec.config.sac.hidden = vec![8];
        spec.config.sac.batch_size = 16;
        spec.config.sac.buffer_size = 1_000;
        spec.config.sac.learning_starts = 100;
        spec.config.sac.threads = 1;
        spec.config.train.total_steps = BASE_STEPS;
        spec.config.train.eval_every = 0;
        spec.config.train.progress_bar = false;
        spec.config.train.eval.episodes = 1;
        spec.config.train.eval.tail.bootstrap_resamples = 10;
        spec.trainer(Some(&dir)).and_then(|mut t| t.run()).expect("base run");
        (dir, spec)
    })
}
