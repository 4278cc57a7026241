//! Checkpoints: safetensors for tensors, a JSON sidecar for everything else, written atomically.
//!
//! A checkpoint folder holds, for each saved step `N`,
//!
//! | file | contents |
//! |---|---|
//! | `weights-N.safetensors` | every tensor: network weights (`actor.0.weight`, `q1.online.1.bias`, …), optimiser moments (`adam.q1.m`, …), the replay buffer (`replay.*`) |
//! | `state-N.json` | the [`Sidecar`]: format version, what kind of learner, the weights file's size and FNV-1a hash, and the learner's and trainer's state (configuration, step counters, RNG states, λ, α, optimiser step counts) |
//! | `latest.json` | the name of the newest complete sidecar |
//!
//! Each file is written to a temporary name, flushed to disk and renamed into place, and
//! `latest.json` is replaced last: a crash at any moment leaves `latest.json` naming the previous
//! complete checkpoint. Loading checks the version, the kind, the size and the hash of the
//! weights file, so a corrupt, truncated or mismatched checkpoint is a clear error, never a
//! half-loaded learner. The two newest checkpoints are kept.

use crate::{Error, Result};
use candle_core::{Device, Tensor};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The sidecar format version this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// How many checkpoints a folder keeps.
const KEEP: usize = 2;

/// The JSON sidecar of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sidecar<S> {
    /// [`FORMAT_VERSION`] at writing.
    pub format_version: u32,
    /// What wrote it (`"sac"`, `"cpo"`, ...): loading into another kind is an error.
    pub kind: String,
    /// The step it was taken at.
    pub step: u64,
    /// The weights file, relative to the folder.
    pub weights_file: String,
    /// Its size in bytes.
    pub weights_bytes: u64,
    /// Its FNV-1a 64-bit hash, in hex.
    pub weights_hash: String,
    /// Everything else.
    pub state: S,
}

#[derive(Serialize, Deserialize)]
struct Latest {
    sidecar: String,
}

/// FNV-1a, 64 bits: a fast checksum against truncation and corruption (not a cryptographic hash).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn io<T>(path: &Path, r: std::io::Result<T>) -> Result<T> {
    r.map_err(|e| Error::io(path, e))
}

/// Write `bytes` to `path` atomically: a temporary file, flushed and synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("part")));
    {
        let mut f = io(&tmp, fs::File::create(&tmp))?;
        io(&tmp, f.write_all(bytes))?;
        io(&tmp, f.sync_all())?;
    }
    io(path, fs::rename(&tmp, path))?;
    if let Some(dir) = path.parent()
        && let Ok(d) = fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Save a checkpoint of `kind` at `step` into `dir` (created if needed): `tensors` into
/// safetensors, `state` into the sidecar. Returns the sidecar's path.
pub fn save<S: Serialize>(
    dir: &Path,
    kind: &str,
    step: u64,
    tensors: Vec<(String, Tensor)>,
    state: &S,
) -> Result<PathBuf> {
    io(dir, fs::create_dir_all(dir))?;
    let map: HashMap<String, Tensor> = tensors.into_iter().collect();
    let weights_file = format!("weights-{step:010}.safetensors");
    let weights_path = dir.join(&weights_file);
    // Serialise in memory (safetensors writes a sorted header, so the bytes are deterministic),
    // hash, then write atomically.
    let tmp = dir.join(format!("{weights_file}.build"));
    candle_core::safetensors::save(&map, &tmp)?;
    let bytes = io(&tmp, fs::read(&tmp))?;
    io(&tmp, fs::remove_file(&tmp))?;
    write_atomic(&weights_path, &bytes)?;
    let sidecar = Sidecar {
        format_version: FORMAT_VERSION,
        kind: kind.to_string(),
        step,
        weights_file,
        weights_bytes: bytes.len() as u64,
        weights_hash: format!("{:016x}", fnv1a64(&bytes)),
        state,
    };
    let sidecar_file = format!("state-{step:010}.json");
    let sidecar_path = dir.join(&sidecar_file);
    write_atomic(&sidecar_path, &serde_json::to_vec_pretty(&sidecar)?)?;
    write_atomic(&dir.join("latest.json"), &serde_json::to_vec(&Latest { sidecar: sidecar_file })?)?;
    prune(dir)?;
    Ok(sidecar_path)
}

/// Remove all but the [`KEEP`] newest checkpoints (by step) and stale temporary files.
fn prune(dir: &Path) -> Result<()> {
    let mut steps: Vec<String> = Vec::new();
    for entry in io(dir, fs::read_dir(dir))? {
        let name = io(dir, entry)?.file_name().to_string_lossy().to_string();
        if let Some(step) = name.strip_prefix("state-").and_then(|s| s.strip_suffix(".json")) {
            steps.push(step.to_string());
        }
    }
    steps.sort();
    let stale = steps.len().saturating_sub(KEEP);
    for step in &steps[..stale] {
        for f in [format!("state-{step}.json"), format!("weights-{step}.safetensors")] {
            let p = dir.join(f);
            if p.exists() {
                io(&p, fs::remove_file(&p))?;
            }
        }
    }
    Ok(())
}

/// Load the newest checkpoint of `kind` from `dir`: its tensors and its state. Every check
/// failure (missing file, other kind or version, size or hash mismatch, bad JSON, unreadable
/// safetensors) is an [`Error::Checkpoint`] naming the file.
pub fn load<S: DeserializeOwned>(dir: &Path, kind: &str) -> Result<(HashMap<String, Tensor>, Sidecar<S>)> {
    let latest_path = dir.join("latest.json");
    let latest: Latest = read_json(&latest_path)?;
    let sidecar_path = dir.join(&latest.sidecar);
    // Check the version and the kind before the state's own fields, so that loading another
    // learner's checkpoint says so instead of naming an unknown field.
    let raw: Sidecar<serde_json::Value> = read_json(&sidecar_path)?;
    if raw.format_version != FORMAT_VERSION || raw.kind != kind {
        let Sidecar { format_version, kind: found, .. } = raw;
        return Err(Error::Checkpoint(if format_version != FORMAT_VERSION {
            format!("{}: format version {format_version} (this build reads {FORMAT_VERSION})", sidecar_path.display())
        } else {
            format!("{} holds a {found:?} checkpoint, not {kind:?}", sidecar_path.display())
        }));
    }
    let state: S =
        serde_json::from_value(raw.state).map_err(|e| Error::Checkpoint(format!("{}: {e}", sidecar_path.display())))?;
    let sidecar = Sidecar {
        format_version: raw.format_version,
        kind: raw.kind,
        step: raw.step,
        weights_file: raw.weights_file,
        weights_bytes: raw.weights_bytes,
        weights_hash: raw.weights_hash,
        state,
    };
    let weights_path = dir.join(&sidecar.weights_file);
    let bytes = fs::read(&weights_path)
        .map_err(|e| Error::Checkpoint(format!("{}: cannot read: {e}", weights_path.display())))?;
    if bytes.len() as u64 != sidecar.weights_bytes {
        return Err(Error::Checkpoint(format!(
            "{} has {} bytes, the sidecar says {} (truncated or replaced)",
            weights_path.display(),
            bytes.len(),
            sidecar.weights_bytes
        )));
    }
    let hash = format!("{:016x}", fnv1a64(&bytes));
    if hash != sidecar.weights_hash {
        return Err(Error::Checkpoint(format!(
            "{} has hash {hash}, the sidecar says {} (corrupt)",
            weights_path.display(),
            sidecar.weights_hash
        )));
    }
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| Error::Checkpoint(format!("{}: {e}", weights_path.display())))?;
    Ok((tensors, sidecar))
}

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| Error::Checkpoint(format!("{}: cannot read: {e}", path.display())))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::Checkpoint(format!("{}: {e}", path.display())))
}

/// Check that a checkpointed learner's (observation, action) dimensions `dims` match the
/// environment's spaces; a mismatch is an error naming both.
pub fn check_dims(
    dims: (usize, usize),
    obs_space: &crate::envs::BoxSpace,
    act_space: &crate::envs::BoxSpace,
) -> Result<()> {
    let env = (obs_space.dim(), act_space.dim());
    if dims != env {
        return Err(Error::Checkpoint(format!(
            "the checkpoint's learner has obs/act dims {dims:?}, the environment {env:?}"
        )));
    }
    Ok(())
}

/// A tensor of `name` from a loaded checkpoint, flattened to `f32`, with its length checked.
pub fn vector(tensors: &HashMap<String, Tensor>, name: &str, len: usize) -> Result<Vec<f32>> {
    let t = tensors.get(name).ok_or_else(|| Error::Checkpoint(format!("tensor {name} is missing")))?;
    let v = t.flatten_all()?.to_vec1::<f32>()?;
    if v.len() != len {
        return Err(Error::Checkpoint(format!("tensor {name} has {} values, expected {len}", v.len())));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tailsafe-ckpt-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    fn tensors(x: f32) -> Vec<(String, Tensor)> {
        vec![("a".into(), Tensor::from_slice(&[x, 2.0 * x], 2, &Device::Cpu).expect("tensor"))]
    }

    #[test]
    fn round_trip_keeps_two_and_loads_the_newest() -> Result<()> {
        let d = dir("round");
        for step in [10u64, 20, 30] {
            save(&d, "test", step, tensors(step as f32), &format!("state {step}"))?;
        }
        let (t, side): (_, Sidecar<String>) = load(&d, "test")?;
        assert_eq!(side.step, 30);
        assert_eq!(side.state, "state 30");
        assert_eq!(vector(&t, "a", 2)?, vec![30.0, 60.0]);
        let n = fs::read_dir(&d).expect("dir").count();
        assert_eq!(n, 2 * KEEP + 1, "two checkpoints and latest.json");
        let _ = fs::remove_dir_all(&d);
        Ok(())
    }

    #[test]
    fn corrupt_truncated_and_mismatched_checkpoints_are_named_errors() -> Result<()> {
        let d = dir("corrupt");
        save(&d, "test", 1, tensors(1.0), &1u32)?;
        let err = load::<u32>(&d, "other").expect_err("kind");
        assert!(err.to_string().contains("not \"other\""), "{err}");
        let w = d.join("weights-0000000001.safetensors");
        let mut bytes = fs::read(&w).expect("read");
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        fs::write(&w, &bytes).expect("write");
        let err = load::<u32>(&d, "test").expect_err("hash");
        assert!(err.to_string().contains("corrupt"), "{err}");
        fs::write(&w, &bytes[..10]).expect("write");
        let err = load::<u32>(&d, "test").expect_err("size");
        assert!(err.to_string().contains("truncated"), "{err}");
        fs::write(d.join("state-0000000001.json"), b"{ not json").expect("write");
        let err = load::<u32>(&d, "test").expect_err("json");
        assert!(err.to_string().contains("state-0000000001.json"), "{err}");
        let err = load::<u32>(&dir("missing"), "test").expect_err("missing");
        assert!(err.to_string().contains("latest.json"), "{err}");
        let _ = fs::remove_dir_all(&d);
        Ok(())
    }

    #[test]
    fn an_interrupted_write_leaves_the_previous_checkpoint_loadable() -> Result<()> {
        let d = dir("interrupt");
        save(&d, "test", 5, tensors(5.0), &5u32)?;
        // A crash after the new weights were written but before latest.json moved.
        fs::write(d.join("weights-0000000006.safetensors"), b"partial").expect("write");
        fs::write(d.join("state-0000000006.json.tmp"), b"{").expect("write");
        let (t, side): (_, Sidecar<u32>) = load(&d, "test")?;
        assert_eq!((side.step, side.state), (5, 5));
        assert_eq!(vector(&t, "a", 2)?, vec![5.0, 10.0]);
        let _ = fs::remove_dir_all(&d);
        Ok(())
    }
}
