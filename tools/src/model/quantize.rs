//! Post-training int8 quantisation (the TFLite scheme) of lowered layers, calibrated on grids.
//!
//! Activation ranges come from running the f32 model over the calibration grids and recording
//! every layer's output before and after its activation; each range is widened to contain 0 and
//! mapped onto -128..=127 (asymmetric). Weights are symmetric per output channel
//! (`scale = max |w| / 127`), biases int32 at `input_scale * weight_scale`. The real
//! requantisation multiplier is split into a Q31 multiplier and a shift like TFLite's
//! `QuantizeMultiplier` (round half away from zero). Softsign layers requantise to their
//! pre-activation range and map through a 256-entry table to the output range.

use anyhow::{Result, bail};
use trajguide_core::nn::format;
use trajguide_core::nn::{Activation, LayerKind, Model, naive};
use trajguide_core::preprocess::Grid;

use super::lower::Lowered;
pub use super::tgm::encode;

/// Scale and zero point of an int8 tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// `real = scale * (q - zero_point)`.
    pub scale: f32,
    /// Zero point.
    pub zero_point: i32,
}

impl Params {
    /// Asymmetric parameters covering `[lo, hi]` widened to contain 0.
    pub fn from_range(lo: f32, hi: f32) -> Params {
        let (lo, hi) = (lo.min(0.0) as f64, hi.max(0.0) as f64);
        let scale = ((hi - lo) / 255.0).max(1e-9);
        let zero_point = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
        Params {
            scale: scale as f32,
            zero_point,
        }
    }

    fn quantize(&self, x: f64) -> i8 {
        (x / self.scale as f64 + self.zero_point as f64)
            .round()
            .clamp(-128.0, 127.0) as i8
    }
}

/// TFLite's `QuantizeMultiplier`: `m = M * 2^(shift - 31)` with `M` in `[2^30, 2^31)`.
pub fn quantize_multiplier(m: f64) -> (i32, i32) {
    if m <= 0.0 || !m.is_finite() {
        return (0, 0);
    }
    let mut shift = m.log2().floor() as i32 + 1;
    let mut q = m / 2f64.powi(shift);
    // Guard the log2 rounding at exact powers of two.
    while q >= 1.0 {
        q /= 2.0;
        shift += 1;
    }
    while q < 0.5 {
        q *= 2.0;
        shift -= 1;
    }
    let mut fixed = (q * (1u64 << 31) as f64).round() as i64;
    if fixed == 1 << 31 {
        fixed /= 2;
        shift += 1;
    }
    if shift < -31 {
        return (0, 0);
    }
    (fixed as i32, shift.min(30))
}

/// An int8 layer owning its parameters.
#[derive(Clone, Debug)]
pub struct QLayer {
    /// Kind.
    pub kind: LayerKind,
    /// Activation.
    pub activation: Activation,
    /// Quantised parameters for layers with weights.
    pub q: Option<QData>,
}

/// The owned form of [`QuantSpec`].
#[derive(Clone, Debug)]
pub struct QData {
    pub(super) input: Params,
    pub(super) output: Params,
    pub(super) requant_zero_point: i32,
    pub(super) bias: Vec<i32>,
    pub(super) multiplier: Vec<i32>,
    pub(super) shift: Vec<i32>,
    pub(super) lut: Option<[i8; 256]>,
    pub(super) weights: Vec<i8>,
}

/// Quantises `layers` (already lowered) using activation ranges measured on `calibration`.
pub fn quantize(layers: &[Lowered], f32_file: &[u8], calibration: &[Grid]) -> Result<Vec<QLayer>> {
    if calibration.is_empty() {
        bail!("int8 conversion needs calibration rows (--calibration DATA.csv)");
    }
    let model = Model::parse(f32_file).map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = layers.len();
    let mut ranges = vec![[(f32::MAX, f32::MIN); 2]; n];
    // Largest |value| of each layer's activated output per last-axis feature: which inputs of
    // the next Dense ever carry anything.
    let mut feature_max: Vec<Vec<f32>> = model
        .layers()
        .iter()
        .map(|l| vec![0f32; l.output.1])
        .collect();
    let mut scratch = vec![0f32; naive::scratch_len(&model)];
    let mut out = vec![0f32; model.outputs()];
    for g in calibration {
        naive::run_observed(&model, g, &mut scratch, &mut out, &mut |i, post, values| {
            let r = &mut ranges[i][post as usize];
            for &v in values {
                r.0 = r.0.min(v);
                r.1 = r.1.max(v);
            }
            if post {
                let fm = &mut feature_max[i];
                let cols = fm.len();
                for (j, &v) in values.iter().enumerate() {
                    fm[j % cols] = fm[j % cols].max(v.abs());
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("calibration: {e}"))?;
    }
    let mut input = Params {
        scale: 1.0 / 255.0,
        zero_point: format::INPUT_ZERO_POINT,
    };
    let mut result = Vec::with_capacity(n);
    for (i, l) in layers.iter().enumerate() {
        let (outputs, rows_per_output) = match l.kind {
            LayerKind::Dense { outputs, .. } => (outputs as usize, None),
            LayerKind::Conv1d { filters, .. } => (filters as usize, Some(())),
            LayerKind::MaxPoolRows { .. } | LayerKind::Flatten => {
                result.push(QLayer {
                    kind: l.kind,
                    activation: l.activation,
                    q: None,
                });
                continue;
            }
        };
        let _ = rows_per_output;
        let [pre, post] = ranges[i];
        let output = Params::from_range(post.0, post.1);
        let target = if l.activation == Activation::Softsign {
            Params::from_range(pre.0, pre.1)
        } else {
            output
        };
        let k = l.kernel.len() / outputs;
        // A Dense's weight rows whose input never carried a value in calibration (dead ReLU
        // units) do not set the channel's scale: BatchNorm folded in after such a unit divides
        // by the square root of a near-zero variance and makes those rows ~30x the others, which
        // would cost every live weight of the channel its precision. Those rows saturate
        // instead; they multiply zeros.
        let live: Vec<bool> = match (l.kind, i.checked_sub(1).map(|p| &feature_max[p])) {
            (LayerKind::Dense { .. }, Some(fm)) if fm.len() == k && fm.iter().any(|&m| m > 0.0) => {
                fm.iter().map(|&m| m > 0.0).collect()
            }
            _ => vec![true; k],
        };
        let mut weights = vec![0i8; l.kernel.len()];
        let (mut bias, mut multiplier, mut shift) =
            (vec![0; outputs], vec![0; outputs], vec![0; outputs]);
        for o in 0..outputs {
            let max = (0..k)
                .filter(|&r| live[r])
                .map(|r| l.kernel[r * outputs + o].abs())
                .fold(0f32, f32::max);
            let ws = if max > 0.0 { max as f64 / 127.0 } else { 1.0 };
            for r in 0..k {
                weights[r * outputs + o] = (l.kernel[r * outputs + o] as f64 / ws)
                    .round()
                    .clamp(-127.0, 127.0) as i8;
            }
            let acc_scale = input.scale as f64 * ws;
            // Saturated to what the format accepts: the bound keeps the i32 accumulator from
            // overflowing (`max_int8_bias`, docs/models.md).
            let limit = trajguide_core::nn::format::max_int8_bias(k) as f64;
            bias[o] = (l.bias[o] as f64 / acc_scale).round().clamp(-limit, limit) as i32;
            (multiplier[o], shift[o]) = quantize_multiplier(acc_scale / target.scale as f64);
        }
        let lut = (l.activation == Activation::Softsign).then(|| {
            std::array::from_fn(|j| {
                let r = target.scale as f64 * (j as f64 - 128.0 - target.zero_point as f64);
                output.quantize(r / (1.0 + r.abs()))
            })
        });
        result.push(QLayer {
            kind: l.kind,
            activation: l.activation,
            q: Some(QData {
                input,
                output,
                requant_zero_point: target.zero_point,
                bias,
                multiplier,
                shift,
                lut,
                weights,
            }),
        });
        input = output;
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multiplier_matches_tflite_examples() {
        assert_eq!(quantize_multiplier(0.5), (1 << 30, 0));
        assert_eq!(quantize_multiplier(0.25), (1 << 30, -1));
        let (m, s) = quantize_multiplier(0.003);
        let back = m as f64 * 2f64.powi(s - 31);
        assert!((back - 0.003).abs() < 1e-11, "{back}");
        assert!((1 << 30..i32::MAX).contains(&m));
    }

    #[test]
    fn params_cover_zero_and_the_range() {
        let p = Params::from_range(-1.0, 3.0);
        assert_eq!(p.quantize(0.0) as i32, p.zero_point);
        assert_eq!(p.quantize(-1.0), -128);
        assert_eq!(p.quantize(3.0), 127);
    }
}
