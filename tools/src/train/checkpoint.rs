//! Training checkpoints: after every epoch `train` saves all it needs to go on (the weights,
//! the best epoch's weights, Adam's moments and step, the dropout generator and the loss
//! history) to `OUTPUT.checkpoint`, atomically. `train --resume` continues after the last
//! saved epoch and ends with the same model, bit for bit, as a run that was never stopped: the
//! shuffle of each epoch comes from the seed and the epoch, and everything else is in the file.
//!
//! The file records what it was trained with (the data file's size and CRC, and every option
//! but `--epochs` and `--patience`); a resume with anything else is refused.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use candle_core::Tensor;

use super::Epoch;

/// Everything a resumed run needs.
pub struct State {
    /// Epochs finished.
    pub epochs: usize,
    /// The best epoch so far, and its validation loss.
    pub best: (usize, f64),
    /// The finished epochs' numbers.
    pub history: Vec<Epoch>,
    /// The weights now, and at the best epoch ([`super::net::Net::snapshot`] order).
    pub now: Vec<Tensor>,
    /// See `now`.
    pub best_weights: Vec<Tensor>,
    /// Adam's first and second moments and its step count.
    pub adam: (Vec<Vec<f32>>, Vec<Vec<f32>>, i32),
    /// The dropout generator's state.
    pub rng: u64,
}

/// What a checkpoint must have been trained with to be resumed.
pub fn fingerprint(o: &super::Options, data: &[u8]) -> String {
    format!(
        "arch={} data_bytes={} data_crc32={:08x} batch={} lr={:e} seed={} mirror={} split={}/{}/{} max_rows={:?} skip_empty={}",
        o.arch.name(),
        data.len(),
        crc32fast::hash(data),
        o.batch,
        o.lr,
        o.seed,
        o.mirror,
        o.split[0],
        o.split[1],
        o.split[2],
        o.max_rows,
        o.skip_empty
    ) + if o.cosine { " cosine" } else { "" }
}

fn flat(t: &Tensor) -> Result<(Vec<usize>, Vec<u8>)> {
    let v = t.flatten_all()?.to_vec1::<f32>()?;
    Ok((
        t.dims().to_vec(),
        v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    ))
}

/// Writes `state` to `path` (atomically).
pub fn save(path: &Path, state: &State, fingerprint: &str) -> Result<()> {
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (prefix, set) in [("now", &state.now), ("best", &state.best_weights)] {
        for (i, t) in set.iter().enumerate() {
            let (shape, bytes) = flat(t)?;
            tensors.push((format!("{prefix}.{i}"), shape, bytes));
        }
    }
    for (prefix, set) in [("adam_m", &state.adam.0), ("adam_v", &state.adam.1)] {
        for (i, v) in set.iter().enumerate() {
            let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            tensors.push((format!("{prefix}.{i}"), vec![v.len()], bytes));
        }
    }
    let history: Vec<[f64; 4]> = state
        .history
        .iter()
        .map(|e| [e.train_loss, e.val_loss, e.val_argmax, e.seconds])
        .collect();
    let meta = HashMap::from([
        ("trajguide.checkpoint".to_owned(), "1".to_owned()),
        ("fingerprint".to_owned(), fingerprint.to_owned()),
        ("epochs".to_owned(), state.epochs.to_string()),
        ("best".to_owned(), state.best.0.to_string()),
        ("best_loss".to_owned(), state.best.1.to_bits().to_string()),
        (
            "history".to_owned(),
            serde_json::to_string(
                &history
                    .iter()
                    .map(|h| h.map(f64::to_bits))
                    .collect::<Vec<_>>(),
            )?,
        ),
        ("adam_step".to_owned(), state.adam.2.to_string()),
        ("rng".to_owned(), state.rng.to_string()),
    ]);
    crate::atomic::write(path, &super::f32_safetensors(&tensors, meta)?)
}

/// Reads the checkpoint at `path`, refusing one trained with another `fingerprint`.
pub fn load(path: &Path, fingerprint: &str, device: &candle_core::Device) -> Result<State> {
    // Read, then replaced after the next epoch: the one file that is an input and an output
    // by design, so not announced to `paths`.
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let bad = || format!("{}: not a trajguide training checkpoint", path.display());
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).with_context(bad)?;
    let meta = header.metadata().as_ref().with_context(bad)?;
    let get = |k: &str| meta.get(k).with_context(bad);
    if get("trajguide.checkpoint")? != "1" {
        bail!(bad());
    }
    let saved = get("fingerprint")?;
    if saved != fingerprint {
        bail!(
            "{}: saved by a run with other options or data ({saved}); this run has {fingerprint}",
            path.display()
        );
    }
    let number = |k: &str| -> Result<u64> { get(k)?.parse().with_context(bad) };
    let st = safetensors::SafeTensors::deserialize(&bytes).with_context(bad)?;
    let floats = |name: &str| -> Result<(Vec<usize>, Vec<f32>)> {
        let t = st.tensor(name).with_context(bad)?;
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok((t.shape().to_vec(), v))
    };
    let count = |prefix: &str| st.names().iter().filter(|n| n.starts_with(prefix)).count();
    let tensors = |prefix: &str| -> Result<Vec<Tensor>> {
        (0..count(&format!("{prefix}.")))
            .map(|i| {
                let (shape, v) = floats(&format!("{prefix}.{i}"))?;
                Ok(Tensor::from_vec(v, shape, device)?)
            })
            .collect()
    };
    let vectors = |prefix: &str| -> Result<Vec<Vec<f32>>> {
        (0..count(&format!("{prefix}.")))
            .map(|i| Ok(floats(&format!("{prefix}.{i}"))?.1))
            .collect()
    };
    let history: Vec<[u64; 4]> = serde_json::from_str(get("history")?).with_context(bad)?;
    Ok(State {
        epochs: number("epochs")? as usize,
        best: (
            number("best")? as usize,
            f64::from_bits(number("best_loss")?),
        ),
        history: history
            .iter()
            .map(|h| Epoch {
                train_loss: f64::from_bits(h[0]),
                val_loss: f64::from_bits(h[1]),
                val_argmax: f64::from_bits(h[2]),
                seconds: f64::from_bits(h[3]),
            })
            .collect(),
        now: tensors("now")?,
        best_weights: tensors("best")?,
        adam: (
            vectors("adam_m")?,
            vectors("adam_v")?,
            get("adam_step")?.parse().with_context(bad)?,
        ),
        rng: number("rng")?,
    })
}
