//! `trajguide train`: the paper's networks trained with candle on the CPU.
//!
//! Decisions (where the paper is silent):
//! - The split shuffles rows with the seed, then takes train / test / validation in that order
//!   (72 / 20 / 8 by default). Mirroring (`--mirror`) augments the training rows only, after
//!   the split, so that no mirrored twin of a test row is trained on.
//! - Early stopping watches the validation loss and restores the best epoch's weights
//!   (`restore_best_weights`), so the written model is the one the curves point at.
//! - The reported train loss is the mean over the epoch's batches in training mode (dropout on),
//!   as Keras reports it; the validation loss is computed in inference mode.
//! - Adam is candle-nn's `AdamW` with weight decay 0 (which is Adam), fused into one loop per
//!   variable ([`adam`]), learning rate 1e-4,
//!   betas 0.9 / 0.999 and epsilon 1e-7 as Keras. candle adds epsilon to `sqrt(v_hat)`; Keras
//!   adds it to `sqrt(v)` with the bias correction folded into the step size — the two differ
//!   only by a rescaling of epsilon early in training.

pub mod adam;
pub mod binary;
pub mod checkpoint;
pub mod net;
pub mod pool;
pub mod rows;

/// Sets the process up for training. Call it first in `main`, before any thread starts.
///
/// - candle's kernels get one thread unless `RAYON_NUM_THREADS` or `CANDLE_NUM_THREADS` says
///   otherwise: on this project's 2-core machine two threads synchronising around every
///   batch-32 product were slower than one, for both networks (BENCHMARKS.md, "Training").
/// - glibc keeps the memory of freed tensors (mmap threshold 64 MB, trim threshold 256 MB)
///   instead of handing it back to the kernel after every op and faulting it in again: those
///   page faults were about a third of an MLP epoch.
///
/// # Safety
///
/// It sets an environment variable, so no other thread may be running.
// The two measured process settings above need `set_var` and `mallopt`.
#[allow(unsafe_code)]
pub unsafe fn prepare_process() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none()
        && std::env::var_os("CANDLE_NUM_THREADS").is_none()
    {
        // SAFETY: the caller guarantees that no other thread reads the environment.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only changes glibc's allocation thresholds.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::Tensor;

use crate::bounds;
use crate::data::{self, Rows};
use crate::metrics::{self, Metrics};
pub use net::{Arch, Net};

/// Options of `trajguide train`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct Options {
    /// Architecture.
    #[arg(long, value_enum, default_value_t = Arch::Mlp)]
    pub arch: Arch,
    /// Dataset CSV (p0..p1023,linear,angular[,...]).
    #[arg(long)]
    pub data: PathBuf,
    /// Most epochs.
    #[arg(long, allow_hyphen_values = true, default_value_t = 50, value_parser = bounds::count::<usize>(1, 100_000))]
    pub epochs: usize,
    /// Batch size.
    #[arg(long, allow_hyphen_values = true, default_value_t = 32, value_parser = bounds::count::<usize>(1, 65_536))]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-4, value_parser = bounds::positive64(1.0))]
    pub lr: f64,
    /// Lower the learning rate along a half cosine, from --lr in the first epoch towards 0
    /// after --epochs ([`lr_at`]); off by default (the paper's constant rate).
    #[arg(long)]
    pub cosine: bool,
    /// Seed of weights, split, shuffling and dropout.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Add each training row mirrored left-right with angular velocity negated.
    #[arg(long)]
    pub mirror: bool,
    /// Train/test/validation percentages.
    #[arg(long, allow_hyphen_values = true, default_value = "72/20/8", value_parser = bounds::parsed(parse_split))]
    pub split: [u32; 3],
    /// Stop after this many epochs without a better validation loss.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::count::<usize>(1, 100_000))]
    pub patience: usize,
    /// Use only the first N rows of the file.
    #[arg(long, allow_hyphen_values = true, value_parser = bounds::count::<usize>(1, 1_000_000_000))]
    pub max_rows: Option<usize>,
    /// Output model (.safetensors); the loss curves (.loss.csv, .loss.png) and the test
    /// metrics (.metrics.json) are written beside it, and during training the checkpoint
    /// (.checkpoint, removed at the end).
    #[arg(long)]
    pub output: PathBuf,
    /// Continue a stopped run from OUTPUT.checkpoint (saved after every epoch), with the same
    /// data and options; it ends with the same model as a run never stopped. `--epochs` and
    /// `--patience` may change: with `--epochs` at most the epochs done, it trains no more and
    /// writes the best epoch's model (finishing a run stopped early).
    #[arg(long)]
    pub resume: bool,
    /// Leave out rows whose grid has no line cell: the guide never hands such a grid to the
    /// network (the line is lost, the safety machine steers), so they only teach it to guess.
    /// Off by default so datasets train as they did; `dataset synth` and `dagger` write none.
    #[arg(long)]
    pub skip_empty: bool,
}

/// The learning rate of epoch `epoch` (from 0): `--lr`, or with `--cosine`
/// `lr · (1 + cos(π · epoch / epochs)) / 2`, which halves it at mid-run and ends one step
/// above 0.
pub fn lr_at(o: &Options, epoch: usize) -> f64 {
    if !o.cosine {
        return o.lr;
    }
    let t = epoch.min(o.epochs) as f64 / o.epochs as f64;
    o.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Where [`fit_with`] saves a checkpoint after each epoch, and whether it starts from one.
pub struct Plan {
    /// The checkpoint file.
    pub path: PathBuf,
    /// What the run is trained with ([`checkpoint::fingerprint`]).
    pub fingerprint: String,
    /// Start from the checkpoint at `path`.
    pub resume: bool,
}

/// One epoch's numbers.
#[derive(Clone, Copy, Debug)]
pub struct Epoch {
    /// Mean training loss (dropout on).
    pub train_loss: f64,
    /// Validation loss.
    pub val_loss: f64,
    /// Validation argmax agreement.
    pub val_argmax: f64,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// What a training run produced.
pub struct Trained {
    /// The network, with the best epoch's weights.
    pub net: Net,
    /// Per epoch.
    pub history: Vec<Epoch>,
    /// Index of the best epoch.
    pub best: usize,
    /// Metrics on the test split.
    pub test: Metrics,
    /// Rows in (train, test, validation), train after mirroring.
    pub sizes: [usize; 3],
}

/// Predictions of `net` (inference mode) for `rows`.
pub fn predict(net: &mut Net, rows: &Rows) -> Result<Vec<[f32; 2]>> {
    let mut out = Vec::with_capacity(rows.len());
    let chunk = 256;
    for start in (0..rows.len()).step_by(chunk) {
        let n = chunk.min(rows.len() - start);
        let px = &rows.pixels[start * rows.inputs..(start + n) * rows.inputs];
        let x = net::batch_tensor(px, n, net.device())?;
        out.extend(net::rows_of(&net.forward(&x, false)?)?);
    }
    Ok(out)
}

fn targets(rows: &Rows, idx: &[usize], dev: &candle_core::Device) -> Result<Tensor> {
    let v: Vec<f32> = idx.iter().flat_map(|&i| rows.targets[i]).collect();
    Ok(Tensor::from_vec(v, (idx.len(), 2), dev)?)
}

/// Trains on already split rows; `on_epoch` sees each finished epoch (for progress output).
pub fn fit(
    o: &Options,
    train: &Rows,
    val: &Rows,
    test: &Rows,
    on_batch: impl FnMut(usize, usize, f64),
    on_epoch: impl FnMut(usize, &Epoch),
) -> Result<Trained> {
    fit_with(o, None, train, val, test, on_batch, on_epoch)
}

/// [`fit`], saving a checkpoint after each epoch and perhaps starting from one (`plan`).
pub fn fit_with(
    o: &Options,
    plan: Option<&Plan>,
    train: &Rows,
    val: &Rows,
    test: &Rows,
    mut on_batch: impl FnMut(usize, usize, f64),
    mut on_epoch: impl FnMut(usize, &Epoch),
) -> Result<Trained> {
    if train.is_empty() || val.is_empty() {
        bail!(
            "too few rows: {} for training, {} for validation (--split {}/{}/{}{})",
            train.len(),
            val.len(),
            o.split[0],
            o.split[1],
            o.split[2],
            o.max_rows
                .map_or(String::new(), |n| format!(", --max-rows {n}"))
        );
    }
    if o.batch == 0 || o.epochs == 0 {
        bail!("--batch and --epochs must be positive");
    }
    let mut net = Net::new(o.arch, o.seed)?;
    let dev = net.device().clone();
    let mut opt = adam::Adam::new(
        net.vars(),
        adam::AdamParams {
            lr: o.lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
        },
    );
    let mut history = Vec::new();
    let (mut best, mut best_loss, mut snapshot) = (0, f64::INFINITY, net.snapshot()?);
    let (mut first, mut last) = (0, o.epochs);
    if let Some(plan) = plan.filter(|p| p.resume) {
        let saved = checkpoint::load(&plan.path, &plan.fingerprint, &dev)?;
        net.restore(&saved.now)?;
        net.set_rng_state(saved.rng);
        let (m, v, step) = saved.adam;
        opt.restore(m, v, step)?;
        (best, best_loss, snapshot) = (saved.best.0, saved.best.1, saved.best_weights);
        for (i, e) in saved.history.iter().enumerate() {
            on_epoch(i, e);
        }
        history = saved.history;
        first = saved.epochs;
        if first > best + o.patience || first >= o.epochs {
            // Nothing left to train: the run ends here with its best epoch's model, as one
            // would have that was given these `--epochs` and `--patience` from the start.
            // This is how a long run stopped early (Ctrl-C) is finished without more epochs.
            crate::output::stderr(&format!(
                "{}: {first} epochs done, best epoch {}; no more to train with --epochs {} \
                 --patience {}: writing the best epoch's model\n",
                plan.path.display(),
                best + 1,
                o.epochs,
                o.patience
            ));
            last = first;
        }
    }
    let mut order: Vec<usize> = (0..train.len()).collect();
    // Each epoch shuffles the order the last one left: a resumed run replays the shuffles of
    // the epochs it skips.
    for epoch in 0..first {
        data::shuffle(&mut order, o.seed.wrapping_add(epoch as u64 + 1));
    }
    let batches = train.len().div_ceil(o.batch);
    for epoch in first..last {
        let started = Instant::now();
        opt.set_lr(lr_at(o, epoch));
        data::shuffle(&mut order, o.seed.wrapping_add(epoch as u64 + 1));
        let mut total = 0f64;
        let mut px = Vec::with_capacity(o.batch * train.inputs);
        for (k, idx) in order.chunks(o.batch).enumerate() {
            px.clear();
            for &i in idx {
                px.extend_from_slice(train.row(i));
            }
            let x = net::batch_tensor(&px, idx.len(), &dev)?;
            let y = targets(train, idx, &dev)?;
            let loss = net::mse(&net.forward(&x, true)?, &y)?;
            opt.backward_step(&loss)?;
            let l = f64::from(loss.to_scalar::<f32>()?);
            if !l.is_finite() {
                bail!("the training loss became {l} in epoch {}", epoch + 1);
            }
            total += l * idx.len() as f64;
            on_batch(k + 1, batches, total / ((k * o.batch + idx.len()) as f64));
        }
        let pv = predict(&mut net, val)?;
        let mv = metrics::compute(&pv, &val.targets);
        let e = Epoch {
            train_loss: total / train.len() as f64,
            val_loss: mv.mse,
            val_argmax: mv.argmax,
            seconds: started.elapsed().as_secs_f64(),
        };
        on_epoch(epoch, &e);
        history.push(e);
        if e.val_loss < best_loss {
            (best, best_loss, snapshot) = (epoch, e.val_loss, net.snapshot()?);
        } else if epoch - best >= o.patience {
            break;
        }
        if let Some(plan) = plan {
            let (m, v, step) = opt.state();
            let state = checkpoint::State {
                epochs: epoch + 1,
                best: (best, best_loss),
                history: history.clone(),
                now: net.snapshot()?,
                best_weights: snapshot.clone(),
                adam: (m.to_vec(), v.to_vec(), step),
                rng: net.rng_state(),
            };
            checkpoint::save(&plan.path, &state, &plan.fingerprint)?;
        }
    }
    net.restore(&snapshot)?;
    let pt = predict(&mut net, test)?;
    Ok(Trained {
        net,
        history,
        best,
        test: metrics::compute(&pt, &test.targets),
        sizes: [train.len(), test.len(), val.len()],
    })
}

/// The safetensors file of a trained network, in trajguide's naming scheme.
/// `recorded`: how the data's grids were made, kept as `trajguide.preprocess` for `convert`.
pub fn safetensors_bytes(
    net: &Net,
    provenance: &str,
    recorded: Option<&crate::pipeline::Recorded>,
) -> Result<Vec<u8>> {
    let (tensors, layers) = net.named_tensors()?;
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let mut meta = std::collections::HashMap::from([
        ("trajguide.format".to_owned(), "1".to_owned()),
        ("trajguide.arch".to_owned(), net.arch.name().to_owned()),
        ("trajguide.layers".to_owned(), layers),
        ("trajguide.provenance".to_owned(), provenance.to_owned()),
    ]);
    if let Some(r) = recorded {
        meta.insert("trajguide.preprocess".to_owned(), serde_json::to_string(r)?);
    }
    f32_safetensors(&bytes, meta)
}

/// A safetensors file of f32 tensors `(name, shape, little-endian bytes)` and `meta`.
pub fn f32_safetensors(
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    meta: std::collections::HashMap<String, String>,
) -> Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|(n, s, b)| {
            Ok((
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(safetensors::serialize(views, Some(meta))?)
}

/// `path` with its extension replaced by `ext` (e.g. `loss.csv`).
pub fn beside(path: &Path, ext: &str) -> PathBuf {
    path.with_extension(ext)
}

/// The loss curves as CSV.
pub fn history_csv(h: &[Epoch]) -> String {
    let mut s = String::from("epoch,train_loss,val_loss,val_argmax,seconds\n");
    for (i, e) in h.iter().enumerate() {
        let _ = writeln!(
            s,
            "{},{:.6},{:.6},{:.4},{:.2}",
            i + 1,
            e.train_loss,
            e.val_loss,
            e.val_argmax,
            e.seconds
        );
    }
    s
}

/// The loss curves as a picture (train vs validation, like the paper's figures).
pub fn history_png(arch: Arch, h: &[Epoch]) -> image::RgbImage {
    let tr: Vec<(f32, f32)> = h
        .iter()
        .enumerate()
        .map(|(i, e)| ((i + 1) as f32, e.train_loss as f32))
        .collect();
    let va: Vec<(f32, f32)> = h
        .iter()
        .enumerate()
        .map(|(i, e)| ((i + 1) as f32, e.val_loss as f32))
        .collect();
    let title = format!("{} training: loss (MSE, log scale) per epoch", arch.name());
    crate::chart::line_chart(
        &crate::chart::Chart {
            title: &title,
            x_label: "epoch",
            y_label: "MSE",
            series: &[
                crate::chart::Series {
                    label: "train",
                    colour: [31, 119, 180],
                    points: &tr,
                },
                crate::chart::Series {
                    label: "validation",
                    colour: [255, 127, 14],
                    points: &va,
                },
            ],
            log_y: true,
        },
        720,
        420,
    )
}

/// Runs the command: reads, splits, trains with a progress bar, writes the model, the curves and
/// the test metrics.
pub fn run(o: &Options) -> Result<String> {
    if o.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!("--output {}: must end in .safetensors", o.output.display());
    }
    // Read once: parsed into rows, and fingerprinted for the checkpoint.
    let text = crate::paths::read_to_string(&o.data)?;
    let mut rows = data::parse_at(&o.data, &text, 1024)?;
    let recorded = crate::pipeline::Recorded::read_beside(&o.data)?;
    if let Some((r, path)) = &recorded {
        let (w, h) = crate::pipeline::parse_grid(&r.grid)?;
        if w * h != rows.inputs {
            bail!(
                "{}: grid {} is not the data's {} pixels per row (a stale or copied record?)",
                path.display(),
                r.grid,
                rows.inputs
            );
        }
    }
    // Every output is checked before the first epoch, not found unwritable after the last.
    let saved = beside(&o.output, "checkpoint");
    for out in [
        o.output.clone(),
        beside(&o.output, "loss.csv"),
        beside(&o.output, "loss.png"),
        beside(&o.output, "metrics.json"),
        saved.clone(),
    ] {
        crate::paths::output(&out)?;
    }
    if o.resume && !saved.is_file() {
        bail!("--resume: no checkpoint {} to resume from", saved.display());
    }
    if !o.resume && saved.exists() {
        bail!(
            "{} is left from a stopped run: add --resume to continue it, or remove it",
            saved.display()
        );
    }
    let plan = Plan {
        path: saved,
        fingerprint: checkpoint::fingerprint(o, text.as_bytes()),
        resume: o.resume,
    };
    if let Some(n) = o.max_rows {
        rows = rows.select(&(0..n.min(rows.len())).collect::<Vec<_>>());
    }
    let empty = if o.skip_empty {
        let (kept, empty) = rows.without_empty();
        rows = kept;
        empty
    } else {
        0
    };
    if rows.is_empty() {
        bail!(
            "{}: every row has an empty grid (--skip-empty)",
            o.data.display()
        );
    }
    let (train, test, val) = rows.split(o.split, o.seed)?;
    let train = if o.mirror {
        train.with_mirrored()
    } else {
        train
    };
    let bar = crate::progress::bar(train.len().div_ceil(o.batch.max(1)) as u64, "epoch 1");
    let started = Instant::now();
    let epochs = o.epochs;
    let t = fit_with(
        o,
        Some(&plan),
        &train,
        &val,
        &test,
        |k, _, loss| {
            bar.set_position(k as u64);
            if k % 16 == 0 {
                bar.set_message(format!("loss {loss:.4}"));
            }
        },
        |i, e| {
            let line = format!(
                "epoch {:>3}/{epochs}: train loss {:.4}  validation loss {:.4}  argmax {:.3}  ({:.1} s)",
                i + 1,
                e.train_loss,
                e.val_loss,
                e.val_argmax,
                e.seconds
            );
            // Off a terminal the bar writes only now and then; the epoch lines belong in logs.
            if bar.is_hidden() || !crate::progress::on_terminal() {
                crate::output::stderr(&format!("{line}\n"));
            } else {
                bar.println(line);
            }
            bar.reset();
        },
    )?;
    bar.finish_and_clear();
    let provenance = format!(
        "trajguide train --arch {} --data {} --seed {} --lr {} --batch {} --split {}/{}/{}{}{} \
         (best epoch {} of {})",
        o.arch.name(),
        o.data.display(),
        o.seed,
        o.lr,
        o.batch,
        o.split[0],
        o.split[1],
        o.split[2],
        if o.mirror { " --mirror" } else { "" },
        if o.cosine { " --cosine" } else { "" },
        t.best + 1,
        t.history.len()
    );
    crate::atomic::write(
        &o.output,
        &safetensors_bytes(&t.net, &provenance, recorded.as_ref().map(|(r, _)| r))?,
    )?;
    crate::atomic::write(
        &beside(&o.output, "loss.csv"),
        history_csv(&t.history).as_bytes(),
    )?;
    crate::pictures::save_png(
        &history_png(o.arch, &t.history),
        &beside(&o.output, "loss.png"),
    )?;
    let per_epoch = t.history.iter().map(|e| e.seconds).sum::<f64>() / t.history.len() as f64;
    let metrics = serde_json::json!({
        "arch": o.arch.name(),
        "rows": {"train": t.sizes[0], "test": t.sizes[1], "validation": t.sizes[2],
                 "dropped_zero_targets": rows.dropped,
                 "soft_deleted": rows.soft_deleted, "skipped_empty": empty},
        "epochs": t.history.len(),
        "best_epoch": t.best + 1,
        "seconds_per_epoch": per_epoch,
        "validation_loss": t.history[t.best].val_loss,
        "test": metrics::json(&t.test),
    });
    crate::atomic::write(
        &beside(&o.output, "metrics.json"),
        serde_json::to_string_pretty(&metrics)?.as_bytes(),
    )?;
    // Finished: the checkpoint has done its job.
    let _ = std::fs::remove_file(&plan.path);
    let mut s = String::new();
    writeln!(
        s,
        "{}: {} training rows{}, {} test, {} validation{}; {} epochs ({:.1} s each, {:.0} s in all), best {}",
        o.arch.name(),
        t.sizes[0],
        if o.mirror { " (with mirrored)" } else { "" },
        t.sizes[1],
        t.sizes[2],
        if empty > 0 {
            format!(" ({empty} rows with an empty grid left out)")
        } else {
            String::new()
        },
        t.history.len(),
        per_epoch,
        started.elapsed().as_secs_f64(),
        t.best + 1
    )?;
    writeln!(s, "test split:")?;
    s.push_str(&metrics::table(o.arch.name(), &t.test));
    writeln!(
        s,
        "wrote {} (+ .loss.csv, .loss.png, .metrics.json)",
        o.output.display()
    )?;
    match &recorded {
        Some((r, path)) => writeln!(
            s,
            "preprocessing recorded in the model, from {}: {}",
            path.display(),
            r.describe()
        )?,
        None => writeln!(
            s,
            "no {} beside the data: give `model convert` the preprocessing options",
            crate::pipeline::Recorded::beside(&o.data).display()
        )?,
    }
    Ok(s)
}

/// Parses `72/20/8`.
pub fn parse_split(s: &str) -> Result<[u32; 3]> {
    let parts: Vec<u32> = s
        .split('/')
        .map(|p| p.trim().parse::<u32>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("split `{s}` is not three numbers like 72/20/8"))?;
    let [a, b, c] = parts[..] else {
        bail!("split `{s}` is not three numbers like 72/20/8");
    };
    if a + b + c != 100 || a == 0 || b == 0 || c == 0 {
        bail!("split `{s}` must be three parts of at least 1 adding up to 100");
    }
    Ok([a, b, c])
}
