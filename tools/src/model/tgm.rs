//! Lowered layers → a `.tgm` file's bytes: the one encoder for f32 ([`Lowered`]) and int8
//! ([`QLayer`]) models, on top of core's allocation-free [`format::encode`].

use anyhow::{Result, anyhow, bail};
use trajguide_core::nn::format::{self, Header, LayerSpec, PreprocessSettings, QuantSpec};

use super::lower::Lowered;
use super::quantize::QLayer;

/// A layer the encoder writes: its record and weights as core's writer takes them.
pub trait TgmLayer {
    /// Whether layers of this type make an int8 file (else f32).
    const INT8: bool;

    /// The layer as core's writer takes it, borrowing its weights.
    fn spec(&self) -> LayerSpec<'_>;
}

impl TgmLayer for Lowered {
    const INT8: bool = false;

    fn spec(&self) -> LayerSpec<'_> {
        LayerSpec {
            kind: self.kind,
            activation: self.activation,
            kernel: &self.kernel,
            bias: &self.bias,
            quant: None,
        }
    }
}

impl TgmLayer for QLayer {
    const INT8: bool = true;

    fn spec(&self) -> LayerSpec<'_> {
        LayerSpec {
            kind: self.kind,
            activation: self.activation,
            kernel: &[],
            bias: &[],
            quant: self.q.as_ref().map(|q| QuantSpec {
                input_zero_point: q.input.zero_point,
                output_zero_point: q.output.zero_point,
                output_scale: q.output.scale,
                requant_zero_point: q.requant_zero_point,
                bias: &q.bias,
                multiplier: &q.multiplier,
                shift: &q.shift,
                lut: q.lut.as_ref(),
                weights: &q.weights,
            }),
        }
    }
}

/// Encodes `layers` (f32 [`Lowered`] or int8 [`QLayer`]) with their header as a `.tgm` file:
/// `inputs` grid cells as one row, the training preprocessing, the colour tree's name (at most
/// 32 bytes) and free provenance text. The file is checked by parsing it back.
pub fn encode<L: TgmLayer>(
    layers: &[L],
    inputs: usize,
    preprocess: PreprocessSettings,
    tree: &str,
    provenance: &str,
) -> Result<Vec<u8>> {
    if tree.len() > 32 {
        bail!("tree name `{tree}` is longer than 32 bytes");
    }
    let inputs = u16::try_from(inputs).map_err(|_| anyhow!("{inputs} inputs is too many"))?;
    let header = Header {
        input: (1, inputs),
        preprocess,
        tree,
        provenance,
        int8: L::INT8,
    };
    let specs: Vec<LayerSpec<'_>> = layers.iter().map(TgmLayer::spec).collect();
    let mut buf = vec![0u8; format::encoded_len(&header, &specs)];
    let n = format::encode(&header, &specs, &mut buf).map_err(|e| anyhow!("{e}"))?;
    buf.truncate(n);
    Ok(buf)
}
