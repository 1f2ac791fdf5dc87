//! trajguide's safetensors naming scheme — what the project's trainer writes and `convert` reads.
//!
//! Metadata (string values):
//! - `trajguide.format`: `"1"`;
//! - `trajguide.arch`: `"mlp"`, `"cnn"` or anything else (informational);
//! - `trajguide.preprocess` (optional): how the training grids were made, the data's
//!   `.preprocess.json` ([`crate::pipeline::Recorded`]);
//! - `trajguide.layers`: a JSON array of the layers in order, each one of
//!   `{"type": "dense", "name": N, "activation": "relu"|"softsign"|"linear"}` (Dense on the last
//!   axis), `{"type": "conv1d", "name": N, "activation": A, "data_format": "channels_first" |
//!   "channels_last"}` (valid padding, stride 1), `{"type": "maxpool", "pool": 3, "axis": 0}`,
//!   `{"type": "batchnorm", "name": N, "epsilon": 0.001}` (last axis), `{"type": "dropout",
//!   "rate": R}`, `{"type": "reshape", "shape": [1, 1024]}`, `{"type": "flatten"}`.
//!
//! Tensors (`F32`, Keras layouts): `N.kernel` (Dense `[in, out]`, Conv1D `[size, in, filters]`)
//! and `N.bias`; BatchNorm `N.gamma`, `N.beta`, `N.moving_mean`, `N.moving_variance`.

use anyhow::{Context, Result, bail};
use safetensors::{Dtype, SafeTensors};
use serde_json::Value;
use trajguide_core::nn::Activation;

use super::source::{SourceLayer, SourceModel};

fn tensor(st: &SafeTensors<'_>, name: &str) -> Result<(Vec<usize>, Vec<f32>)> {
    let t = st
        .tensor(name)
        .with_context(|| format!("tensor `{name}` is missing"))?;
    if t.dtype() != Dtype::F32 {
        bail!("tensor `{name}` is {:?}, expected F32", t.dtype());
    }
    let data = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok((t.shape().to_vec(), data))
}

fn activation(v: &Value, what: &str) -> Result<Activation> {
    match v["activation"].as_str().unwrap_or("linear") {
        "linear" => Ok(Activation::Linear),
        "relu" => Ok(Activation::Relu),
        "softsign" => Ok(Activation::Softsign),
        other => bail!("{what}: activation `{other}` is not supported (linear, relu, softsign)"),
    }
}

/// The preprocessing record a trajguide safetensors file carries (`trajguide.preprocess`,
/// written by `train` from the data's `.preprocess.json`), if any.
pub fn recorded_preprocess(bytes: &[u8]) -> Result<Option<crate::pipeline::Recorded>> {
    let (_, meta) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
    meta.metadata()
        .as_ref()
        .and_then(|m| m.get("trajguide.preprocess"))
        .map(|json| {
            crate::pipeline::Recorded::parse(json).context("metadata `trajguide.preprocess`")
        })
        .transpose()
}

/// Reads a safetensors file's bytes into a source model.
pub fn read(bytes: &[u8]) -> Result<SourceModel> {
    let (_, meta) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let st = SafeTensors::deserialize(bytes).context("not a safetensors file")?;
    let layers_json = meta.get("trajguide.layers").context(
        "metadata `trajguide.layers` is missing: not written in trajguide's naming scheme",
    )?;
    let descs: Vec<Value> = serde_json::from_str(layers_json)
        .context("metadata `trajguide.layers` is not a JSON array")?;
    let mut layers = Vec::new();
    let mut inputs = None;
    for (i, d) in descs.iter().enumerate() {
        let kind = d["type"].as_str().unwrap_or("");
        let name = d["name"].as_str().unwrap_or("").to_owned();
        let what = format!("layer {i} ({kind} `{name}`)");
        let layer = match kind {
            "dense" => {
                let (shape, kernel) = tensor(&st, &format!("{name}.kernel"))?;
                let (_, bias) = tensor(&st, &format!("{name}.bias"))?;
                let [ni, no] = shape[..] else {
                    bail!("{what}: kernel shape {shape:?} is not [in, out]")
                };
                if bias.len() != no {
                    bail!("{what}: bias has {} values, expected {no}", bias.len());
                }
                inputs.get_or_insert(ni);
                SourceLayer::Dense {
                    name,
                    inputs: ni,
                    outputs: no,
                    kernel,
                    bias,
                    activation: activation(d, &what)?,
                }
            }
            "conv1d" => {
                let (shape, kernel) = tensor(&st, &format!("{name}.kernel"))?;
                let (_, bias) = tensor(&st, &format!("{name}.bias"))?;
                let [size, channels, filters] = shape[..] else {
                    bail!("{what}: kernel shape {shape:?} is not [size, in, filters]")
                };
                if bias.len() != filters {
                    bail!("{what}: bias has {} values, expected {filters}", bias.len());
                }
                let channels_first = match d["data_format"].as_str().unwrap_or("channels_last") {
                    "channels_first" => true,
                    "channels_last" => false,
                    other => bail!("{what}: data_format `{other}`"),
                };
                SourceLayer::Conv1d {
                    name,
                    size,
                    channels,
                    filters,
                    kernel,
                    bias,
                    activation: activation(d, &what)?,
                    channels_first,
                }
            }
            "maxpool" => {
                if d["axis"].as_u64().unwrap_or(0) != 0 {
                    bail!("{what}: only pooling over axis 0 is supported");
                }
                SourceLayer::MaxPool {
                    pool: d["pool"].as_u64().context("maxpool needs `pool`")? as usize,
                }
            }
            "batchnorm" => {
                let get = |p: &str| tensor(&st, &format!("{name}.{p}")).map(|t| t.1);
                SourceLayer::BatchNorm {
                    gamma: get("gamma")?,
                    beta: get("beta")?,
                    mean: get("moving_mean")?,
                    variance: get("moving_variance")?,
                    epsilon: d["epsilon"].as_f64().unwrap_or(1e-3) as f32,
                    name,
                }
            }
            "dropout" => SourceLayer::Dropout {
                rate: d["rate"].as_f64().unwrap_or(0.0) as f32,
            },
            "reshape" => {
                let s: Vec<usize> = d["shape"]
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(|v| v.as_u64().map(|x| x as usize))
                            .collect()
                    })
                    .unwrap_or_default();
                let [r, c] = s[..] else {
                    bail!("{what}: shape must be [rows, cols]")
                };
                inputs.get_or_insert(r * c);
                SourceLayer::Reshape { shape: (r, c) }
            }
            "flatten" => SourceLayer::Flatten,
            other => bail!("layer {i}: type `{other}` is not supported"),
        };
        layers.push(layer);
    }
    let inputs = inputs.context("cannot tell the input size: no leading Dense or Reshape")?;
    Ok(SourceModel { inputs, layers })
}
