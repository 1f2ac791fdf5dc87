//! Keras model files → source models, in pure Rust.
//!
//! - [`read_keras`] — the Keras 3 native `.keras` zip (`model.save("m.keras")`): the
//!   architecture in `config.json`, the weights in `model.weights.h5` under
//!   `layers/<snake_case class name>[_<n>]/vars/<i>` (Keras 2.13–2.15 wrote the same under
//!   `_layer_checkpoint_dependencies/`).
//! - [`read_h5`] — the legacy whole-model HDF5 file (`model.save("m.h5")`, Keras 2 or 3): the
//!   architecture in the root attribute `model_config`, the weights under
//!   `model_weights/<layer name>/`, listed by the layer group's `weight_names` attribute.
//!
//! Only Sequential models of the layers [`SourceLayer`] can express are read: InputLayer (the
//! input shape: `(n)`, `(rows, cols)` such as `(1, 1024)`, `(1024, 1)` or `(32, 32)`, or
//! `(a, b, c)` such as `(32, 32, 1)`, all holding the grid's cells in row-major order), Dense, Conv1D (valid padding, stride and dilation 1), MaxPooling1D
//! (channels-last, stride = pool size, valid padding), BatchNormalization (last axis, centred
//! and scaled), Dropout, Reshape to (rows, cols) and Flatten; activations `linear`, `relu` and
//! `softsign`. Anything else, and any weight that is missing or has the wrong shape, is an error
//! naming the layer. The HDF5 side is [`super::hdf5`]; the zip side is the `zip` crate with
//! `flate2`'s pure-Rust (miniz_oxide) backend for deflated entries.

use std::collections::HashMap;
use std::io::Read;

use anyhow::{Context, Result, anyhow, bail, ensure};
use serde_json::Value;
use trajguide_core::nn::Activation;

use super::hdf5;
use super::source::{SourceLayer, SourceModel};

/// The largest archive entry extracted (a guard against zip bombs).
const MAX_ENTRY: u64 = 1 << 30;

/// A weight tensor: shape and row-major values.
type Tensor = (Vec<usize>, Vec<f32>);

/// Reads a Keras 3 `.keras` file's bytes into a source model.
pub fn read_keras(bytes: &[u8]) -> Result<SourceModel> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .context("not a .keras file (not a zip archive)")?;
    let config = entry(&mut zip, "config.json")?;
    let weights = entry(&mut zip, "model.weights.h5")?;
    let config: Value =
        serde_json::from_slice(&config).context("`config.json` in the archive is not JSON")?;
    let file = hdf5::File::parse(&weights).context("`model.weights.h5` in the archive")?;
    let mut store = Keras3 {
        root: file.root().context("`model.weights.h5` in the archive")?,
        used: HashMap::new(),
    };
    convert(&config, &mut store)
}

/// Reads a legacy Keras `.h5` whole-model file's bytes into a source model.
pub fn read_h5(bytes: &[u8]) -> Result<SourceModel> {
    let file = hdf5::File::parse(bytes)?;
    let root = file.root()?;
    let config = root
        .attr_string("model_config")?
        .context("no `model_config` attribute: not a whole-model Keras .h5 file (weights only?)")?;
    let config: Value =
        serde_json::from_str(&config).context("attribute `model_config` is not JSON")?;
    let weights = root
        .child("model_weights")?
        .context("no `model_weights` group: not a whole-model Keras .h5 file")?;
    convert(&config, &mut Legacy { weights })
}

fn entry<R: Read + std::io::Seek>(zip: &mut zip::ZipArchive<R>, name: &str) -> Result<Vec<u8>> {
    let mut f = zip
        .by_name(name)
        .with_context(|| format!("the archive has no `{name}`: not a Keras 3 .keras file"))?;
    let declared = f.size();
    ensure!(
        declared <= MAX_ENTRY,
        "`{name}` in the archive is too large ({declared} bytes)"
    );
    let mut out = Vec::with_capacity(declared.min(64 << 20) as usize);
    (&mut f)
        .take(MAX_ENTRY + 1)
        .read_to_end(&mut out)
        .with_context(|| format!("cannot extract `{name}` from the archive"))?;
    ensure!(
        out.len() as u64 <= MAX_ENTRY,
        "`{name}` in the archive is too large"
    );
    Ok(out)
}

/// Where a model's weights come from.
trait Weights {
    /// The variables `vars` of a layer, in that order. Called for every layer after the input,
    /// in order, with `vars` empty for a layer without weights.
    fn get(&mut self, class: &str, name: &str, vars: &[&str]) -> Result<Vec<Tensor>>;
}

/// `model.weights.h5` inside a `.keras` zip.
struct Keras3<'f, 'a> {
    root: hdf5::Object<'f, 'a>,
    /// Keras's per-class name counters (`dense`, `dense_1`, …).
    used: HashMap<String, usize>,
}

impl Weights for Keras3<'_, '_> {
    fn get(&mut self, class: &str, name: &str, vars: &[&str]) -> Result<Vec<Tensor>> {
        // Keras addresses layers by class, not by name: `saving_lib._save_container_state`.
        let snake = snake_case(class);
        let key = match self.used.get_mut(&snake) {
            Some(n) => {
                *n += 1;
                format!("{snake}_{n}")
            }
            None => {
                self.used.insert(snake.clone(), 0);
                snake
            }
        };
        if vars.is_empty() {
            return Ok(Vec::new());
        }
        let mut group = None;
        for prefix in ["layers", "_layer_checkpoint_dependencies"] {
            if let Some(g) = self.root.child(prefix)? {
                group = g.child(&key)?;
                if group.is_some() {
                    break;
                }
            }
        }
        let group = group
            .ok_or_else(|| anyhow!("no weights group `layers/{key}` in `model.weights.h5`"))?;
        let vars_group = group
            .child("vars")?
            .ok_or_else(|| anyhow!("no `{}/vars` in `model.weights.h5`", group.path()))?;
        if let Some(stored) = vars_group.attr_string("name")?
            && stored != name
        {
            bail!(
                "weights group `{}` belongs to layer `{stored}`",
                vars_group.path()
            );
        }
        let mut members = vars_group.members()?;
        members.sort_by_key(|m| m.parse::<usize>().unwrap_or(usize::MAX));
        let want: Vec<String> = (0..vars.len()).map(|i| i.to_string()).collect();
        ensure!(
            members == want,
            "`{}` holds variables {members:?}, expected {} ({})",
            vars_group.path(),
            vars.len(),
            vars.join(", ")
        );
        want.iter()
            .map(|i| vars_group.open(i)?.read_f32())
            .collect()
    }
}

/// `model_weights` of a legacy `.h5` file.
struct Legacy<'f, 'a> {
    weights: hdf5::Object<'f, 'a>,
}

impl Weights for Legacy<'_, '_> {
    fn get(&mut self, _class: &str, name: &str, vars: &[&str]) -> Result<Vec<Tensor>> {
        if vars.is_empty() {
            return Ok(Vec::new());
        }
        let group = self
            .weights
            .child(name)?
            .ok_or_else(|| anyhow!("no weights group `model_weights/{name}`"))?;
        // Keras splits long lists into `weight_names0`, `weight_names1`, …
        let stored = match group.attr_strings("weight_names")? {
            Some(v) => v,
            None => {
                let mut v = Vec::new();
                for i in 0.. {
                    match group.attr_strings(&format!("weight_names{i}"))? {
                        Some(part) => v.extend(part),
                        None => break,
                    }
                }
                v
            }
        };
        // `cnn/dense_0/kernel` (Keras 3) or `dense_0/kernel:0` (Keras 2) → `kernel`.
        let short = |s: &str| {
            let last = s.rsplit('/').next().unwrap_or(s);
            last.strip_suffix(":0").unwrap_or(last).to_owned()
        };
        let shorts: Vec<String> = stored.iter().map(|s| short(s)).collect();
        let mut sorted_have = shorts.clone();
        sorted_have.sort();
        let mut sorted_want: Vec<&str> = vars.to_vec();
        sorted_want.sort();
        ensure!(
            sorted_have == sorted_want,
            "`{}` lists weights {stored:?}, expected {}",
            group.path(),
            vars.join(", ")
        );
        vars.iter()
            .map(|v| {
                let i = shorts.iter().position(|s| s == v).unwrap_or_default();
                group.open(&stored[i])?.read_f32()
            })
            .collect()
    }
}

/// `keras.src.utils.naming.to_snake_case`: `MaxPooling1D` → `max_pooling1d`.
fn snake_case(name: &str) -> String {
    let s: Vec<char> = name
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == '_')
        .collect();
    // re.sub("(.)([A-Z][a-z]+)", r"\1_\2", s), scanning left to right without overlaps.
    let mut a = Vec::with_capacity(s.len() + 8);
    let mut i = 0;
    while i < s.len() {
        if i + 2 < s.len() && s[i + 1].is_ascii_uppercase() && s[i + 2].is_ascii_lowercase() {
            let mut j = i + 3;
            while j < s.len() && s[j].is_ascii_lowercase() {
                j += 1;
            }
            a.push(s[i]);
            a.push('_');
            a.extend_from_slice(&s[i + 1..j]);
            i = j;
        } else {
            a.push(s[i]);
            i += 1;
        }
    }
    // re.sub("([a-z])([A-Z])", r"\1_\2", a).lower()
    let mut out = String::with_capacity(a.len() + 8);
    let mut i = 0;
    while i < a.len() {
        out.push(a[i]);
        if i + 1 < a.len() && a[i].is_ascii_lowercase() && a[i + 1].is_ascii_uppercase() {
            out.push('_');
            out.push(a[i + 1]);
            i += 2;
        } else {
            i += 1;
        }
    }
    out.to_lowercase()
}

/// An integer, or a one-element list of one (`3` or `[3]`).
fn single(v: &Value) -> Option<u64> {
    match v {
        Value::Array(a) if a.len() == 1 => a[0].as_u64(),
        v => v.as_u64(),
    }
}

fn activation(cfg: &Value) -> Result<Activation> {
    match &cfg["activation"] {
        Value::Null => Ok(Activation::Linear),
        Value::String(s) => match s.as_str() {
            "linear" => Ok(Activation::Linear),
            "relu" => Ok(Activation::Relu),
            "softsign" => Ok(Activation::Softsign),
            other => bail!("activation `{other}` is not supported (linear, relu, softsign)"),
        },
        other => bail!("activation {other} is not supported (linear, relu, softsign)"),
    }
}

/// `[null, d1, ..]` → `[d1, ..]`: one to three positive sizes after the batch axis.
fn input_shape(shape: &Value) -> Result<Vec<usize>> {
    let dims = shape
        .as_array()
        .ok_or_else(|| anyhow!("input shape {shape} is not a list"))?;
    let (batch, sizes) = dims
        .split_first()
        .ok_or_else(|| anyhow!("input shape {shape} is empty"))?;
    ensure!(
        batch.is_null() || batch.as_u64().is_some(),
        "input shape {shape} does not start with the batch size"
    );
    ensure!(
        (1..=3).contains(&sizes.len()),
        "input shape {shape} is not [batch, n], [batch, rows, cols] or [batch, rows, cols, channels]"
    );
    sizes
        .iter()
        .map(|d| {
            d.as_u64()
                .filter(|&n| n > 0)
                .map(|n| n as usize)
                .ok_or_else(|| anyhow!("input shape {shape} has a size {d} that is not positive"))
        })
        .collect()
}

fn use_bias(cfg: &Value) -> Result<()> {
    ensure!(
        cfg["use_bias"].as_bool().unwrap_or(true),
        "use_bias = false is not supported"
    );
    Ok(())
}

/// Checks a tensor's shape against the expected one (`None`: any size on that axis).
fn expect_shape(t: &Tensor, what: &str, want: &[Option<usize>]) -> Result<()> {
    let ok =
        t.0.len() == want.len() && t.0.iter().zip(want).all(|(&d, w)| w.is_none_or(|w| w == d));
    if !ok {
        let want: Vec<String> = want
            .iter()
            .map(|w| w.map_or("?".into(), |w| w.to_string()))
            .collect();
        bail!("{what} has shape {:?}, expected [{}]", t.0, want.join(", "));
    }
    Ok(())
}

/// The layer list of a Sequential model config → a source model.
fn convert(config: &Value, weights: &mut dyn Weights) -> Result<SourceModel> {
    let class = config["class_name"].as_str().unwrap_or("");
    if class != "Sequential" {
        bail!("model class `{class}` is not supported: only Sequential models are");
    }
    let layers = match &config["config"] {
        Value::Array(a) => a, // Keras < 2.2.3
        c => c["layers"]
            .as_array()
            .context("the model config has no layer list")?,
    };
    // The input shape: an InputLayer, or the first layer's batch_input_shape / build_config.
    let mut input = None;
    if let Some(first) = layers.first() {
        let cfg = &first["config"];
        let shape = if first["class_name"] == "InputLayer" {
            let s = &cfg["batch_shape"];
            if s.is_null() {
                &cfg["batch_input_shape"]
            } else {
                s
            }
        } else if !cfg["batch_input_shape"].is_null() {
            &cfg["batch_input_shape"]
        } else {
            &first["build_config"]["input_shape"]
        };
        if !shape.is_null() || first["class_name"] == "InputLayer" {
            input = Some(input_shape(shape).map_err(|e| anyhow!("layer 0 (the input): {e}"))?);
        }
    }
    let mut inputs: Option<usize> = input.as_ref().map(|s| s.iter().product());
    let mut out = Vec::new();
    // A shaped input is the flat grid reshaped: to (rows, cols), or for (a, b, c) to (a·b, c),
    // which every layer acting on the last axis (Dense, BatchNorm) sees the same way.
    if let Some(s) = input.as_deref().filter(|s| s.len() > 1) {
        let last = s[s.len() - 1];
        let rows = s[..s.len() - 1].iter().product();
        out.push(SourceLayer::Reshape {
            shape: (rows, last),
        });
    }
    // The activation's shape without the batch axis, once known.
    let mut shape: Option<Vec<usize>> = input;
    for (i, l) in layers.iter().enumerate() {
        let class = l["class_name"].as_str().unwrap_or("");
        let cfg = &l["config"];
        let name = cfg["name"].as_str().unwrap_or("");
        if i == 0 && class == "InputLayer" {
            continue;
        }
        let what = format!("layer {i} ({class} `{name}`)");
        let layer = convert_layer(class, name, cfg, &mut shape, weights)
            .map_err(|e| anyhow!("{what}: {e:#}"))?;
        if inputs.is_none() {
            inputs = match &layer {
                SourceLayer::Dense { inputs, .. } => Some(*inputs),
                SourceLayer::Reshape { shape: (r, c) } => Some(r * c),
                _ => bail!("{what}: cannot tell the input size: no InputLayer before it"),
            };
        }
        out.push(layer);
    }
    let inputs = inputs.context("the model has no layers")?;
    Ok(SourceModel {
        inputs,
        layers: out,
    })
}

fn convert_layer(
    class: &str,
    name: &str,
    cfg: &Value,
    shape: &mut Option<Vec<usize>>,
    weights: &mut dyn Weights,
) -> Result<SourceLayer> {
    let count = |key: &str| {
        single(&cfg[key])
            .filter(|&v| v > 0)
            .map(|v| v as usize)
            .ok_or_else(|| anyhow!("`{key}` = {} is not a positive integer", cfg[key]))
    };
    let rank2 = |shape: &Option<Vec<usize>>| -> Result<Option<(usize, usize)>> {
        match shape.as_deref() {
            None => Ok(None),
            Some(&[r, c]) => Ok(Some((r, c))),
            Some(s) => bail!("needs a (steps, channels) input, receives shape {s:?}"),
        }
    };
    Ok(match class {
        "Dense" => {
            let units = count("units")?;
            use_bias(cfg)?;
            let activation = activation(cfg)?;
            let [kernel, bias] = take(weights.get(class, name, &["kernel", "bias"])?)?;
            expect_shape(&kernel, "kernel", &[None, Some(units)])?;
            expect_shape(&bias, "bias", &[Some(units)])?;
            let ni = kernel.0[0];
            match shape {
                Some(s) => {
                    let last = s.last_mut().context("Dense on a scalar")?;
                    ensure!(*last == ni, "kernel expects {ni} inputs, receives {last}");
                    *last = units;
                }
                None => *shape = Some(vec![units]),
            }
            SourceLayer::Dense {
                name: name.into(),
                inputs: ni,
                outputs: units,
                kernel: kernel.1,
                bias: bias.1,
                activation,
            }
        }
        "Conv1D" => {
            let filters = count("filters")?;
            let size = count("kernel_size")?;
            let strides = &cfg["strides"];
            ensure!(
                strides.is_null() || single(strides) == Some(1),
                "strides {strides} are not supported (1 only)"
            );
            let dilation = &cfg["dilation_rate"];
            ensure!(
                dilation.is_null() || single(dilation) == Some(1),
                "dilation_rate {dilation} is not supported (1 only)"
            );
            let groups = &cfg["groups"];
            ensure!(
                groups.is_null() || groups.as_u64() == Some(1),
                "groups = {groups} is not supported (1 only)"
            );
            let padding = cfg["padding"].as_str().unwrap_or("valid");
            ensure!(
                padding == "valid",
                "padding `{padding}` is not supported (valid only)"
            );
            let channels_first = match cfg["data_format"].as_str().unwrap_or("channels_last") {
                "channels_first" => true,
                "channels_last" => false,
                other => bail!("data_format `{other}` is not supported"),
            };
            use_bias(cfg)?;
            let activation = activation(cfg)?;
            let [kernel, bias] = take(weights.get(class, name, &["kernel", "bias"])?)?;
            expect_shape(&kernel, "kernel", &[Some(size), None, Some(filters)])?;
            expect_shape(&bias, "bias", &[Some(filters)])?;
            let channels = kernel.0[1];
            if let Some((r, c)) = rank2(shape)? {
                let (steps, ch) = if channels_first { (c, r) } else { (r, c) };
                ensure!(
                    ch == channels,
                    "kernel expects {channels} channels, receives {ch}"
                );
                ensure!(
                    steps >= size,
                    "{steps} steps are fewer than the kernel size {size}"
                );
                let steps = steps - size + 1;
                *shape = Some(if channels_first {
                    vec![filters, steps]
                } else {
                    vec![steps, filters]
                });
            }
            SourceLayer::Conv1d {
                name: name.into(),
                size,
                channels,
                filters,
                kernel: kernel.1,
                bias: bias.1,
                activation,
                channels_first,
            }
        }
        "MaxPooling1D" => {
            let pool = count("pool_size")?;
            let strides = &cfg["strides"];
            ensure!(
                strides.is_null() || single(strides) == Some(pool as u64),
                "strides {strides} are not supported (= pool_size only)"
            );
            let padding = cfg["padding"].as_str().unwrap_or("valid");
            ensure!(
                padding == "valid",
                "padding `{padding}` is not supported (valid only)"
            );
            let format = cfg["data_format"].as_str().unwrap_or("channels_last");
            ensure!(
                format == "channels_last",
                "data_format `{format}` is not supported (channels_last only)"
            );
            take::<0>(weights.get(class, name, &[])?)?;
            if let Some((r, c)) = rank2(shape)? {
                ensure!(r >= pool, "cannot pool {pool} of {r} steps");
                *shape = Some(vec![r / pool, c]);
            }
            SourceLayer::MaxPool { pool }
        }
        "BatchNormalization" => {
            let axis = &cfg["axis"];
            let rank = shape.as_ref().map(Vec::len);
            let last = match single(axis) {
                Some(a) => rank == Some(a as usize),
                None => axis == -1 || (axis.as_array().is_some_and(|a| a.len() == 1 && a[0] == -1)),
            };
            ensure!(last, "axis {axis} is not supported (the last axis only)");
            ensure!(
                cfg["center"].as_bool().unwrap_or(true) && cfg["scale"].as_bool().unwrap_or(true),
                "center = false or scale = false is not supported"
            );
            let epsilon = match &cfg["epsilon"] {
                Value::Null => 1e-3,
                e => e
                    .as_f64()
                    .ok_or_else(|| anyhow!("epsilon {e} is not a number"))?,
            } as f32;
            let vars = ["gamma", "beta", "moving_mean", "moving_variance"];
            let [gamma, beta, mean, variance] = take(weights.get(class, name, &vars)?)?;
            let n = shape
                .as_ref()
                .and_then(|s| s.last().copied())
                .unwrap_or(gamma.0.first().copied().unwrap_or(0));
            for (t, v) in [&gamma, &beta, &mean, &variance].into_iter().zip(vars) {
                expect_shape(t, v, &[Some(n)])?;
            }
            SourceLayer::BatchNorm {
                name: name.into(),
                gamma: gamma.1,
                beta: beta.1,
                mean: mean.1,
                variance: variance.1,
                epsilon,
            }
        }
        "Dropout" => {
            take::<0>(weights.get(class, name, &[])?)?;
            let rate = &cfg["rate"];
            SourceLayer::Dropout {
                rate: rate
                    .as_f64()
                    .ok_or_else(|| anyhow!("rate {rate} is not a number"))?
                    as f32,
            }
        }
        "Reshape" => {
            take::<0>(weights.get(class, name, &[])?)?;
            let t = &cfg["target_shape"];
            let dims: Option<Vec<usize>> = t
                .as_array()
                .and_then(|a| a.iter().map(|v| v.as_u64().map(|v| v as usize)).collect());
            let Some(&[r, c]) = dims.as_deref() else {
                bail!("target_shape {t} is not supported ([rows, cols] only)");
            };
            if let Some(s) = shape {
                let n: usize = s.iter().product();
                ensure!(r * c == n, "cannot reshape {s:?} to [{r}, {c}]");
            }
            *shape = Some(vec![r, c]);
            SourceLayer::Reshape { shape: (r, c) }
        }
        "Flatten" => {
            take::<0>(weights.get(class, name, &[])?)?;
            let format = cfg["data_format"].as_str().unwrap_or("channels_last");
            ensure!(
                format != "channels_first" || shape.as_ref().is_some_and(|s| s.len() < 2),
                "data_format `channels_first` is not supported"
            );
            if let Some(s) = shape {
                *s = vec![s.iter().product()];
            }
            SourceLayer::Flatten
        }
        "InputLayer" => bail!("an InputLayer is only supported first"),
        other => bail!(
            "layer type `{other}` is not supported (Dense, Conv1D, MaxPooling1D, \
             BatchNormalization, Dropout, Reshape, Flatten)"
        ),
    })
}

/// Exactly `N` tensors.
fn take<const N: usize>(v: Vec<Tensor>) -> Result<[Tensor; N]> {
    let n = v.len();
    v.try_into()
        .map_err(|_| anyhow!("{n} weight tensors, expected {N}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snake_case_matches_keras() {
        for (class, snake) in [
            ("Dense", "dense"),
            ("Conv1D", "conv1d"),
            ("MaxPooling1D", "max_pooling1d"),
            ("BatchNormalization", "batch_normalization"),
            ("InputLayer", "input_layer"),
            ("ABcDe", "a_bc_de"),
            ("LSTMCell", "lstm_cell"),
            ("Conv2DTranspose", "conv2d_transpose"),
        ] {
            assert_eq!(snake_case(class), snake, "{class}");
        }
    }

    #[test]
    fn input_shapes() {
        let shape = |v| input_shape(&v);
        assert_eq!(shape(serde_json::json!([null, 1024])).unwrap(), [1024]);
        assert_eq!(
            shape(serde_json::json!([null, 1, 1024])).unwrap(),
            [1, 1024]
        );
        assert_eq!(
            shape(serde_json::json!([1, 32, 32, 1])).unwrap(),
            [32, 32, 1]
        );
        assert!(shape(serde_json::json!([null, 2, 2, 2, 2])).is_err());
        assert!(shape(serde_json::json!([null])).is_err());
        assert!(shape(serde_json::json!("x")).is_err());
        assert!(shape(serde_json::json!([null, 0])).is_err());
        assert!(shape(serde_json::json!([null, 32, null])).is_err());
    }
}
