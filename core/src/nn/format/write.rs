//! Writing a `.tgm` file into a caller's buffer: [`encode`] and [`encoded_len`].

use super::super::{Activation, LayerKind, NnError};
use super::read::Model;
use super::{
    HEADER_LEN, MAGIC, MAX_LAYERS, PRECISION_F32, PRECISION_INT8, PreprocessSettings, RECORD_LEN,
    VERSION, crc32,
};

/// One layer to encode: kind, activation, and its kernel and bias values.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LayerSpec<'w> {
    /// What the layer computes.
    pub kind: LayerKind,
    /// Activation.
    pub activation: Activation,
    /// Kernel values in the layout of [`LayerKind`] (f32 files).
    pub kernel: &'w [f32],
    /// Bias values (f32 files).
    pub bias: &'w [f32],
    /// The int8 form (int8 files; every layer with weights must have it).
    pub quant: Option<QuantSpec<'w>>,
}

/// The int8 form of a Dense or Conv1d layer.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct QuantSpec<'w> {
    /// Input zero point.
    pub input_zero_point: i32,
    /// Output zero point.
    pub output_zero_point: i32,
    /// Output scale.
    pub output_scale: f32,
    /// Zero point of the requantised accumulator (pre-activation for softsign).
    pub requant_zero_point: i32,
    /// int32 bias per output.
    pub bias: &'w [i32],
    /// Requantisation multiplier per output.
    pub multiplier: &'w [i32],
    /// Requantisation shift per output.
    pub shift: &'w [i32],
    /// Softsign table (pre-activation `q + 128` → output), softsign layers only.
    pub lut: Option<&'w [i8; 256]>,
    /// int8 weights in the layout of [`LayerKind`].
    pub weights: &'w [i8],
}

fn spec_bytes(l: &LayerSpec<'_>) -> usize {
    match l.quant {
        Some(q) => {
            16 + 12 * q.bias.len() + q.lut.map_or(0, |_| 256) + q.weights.len().next_multiple_of(4)
        }
        None => (l.kernel.len() + l.bias.len()) * 4,
    }
}

/// Everything a model file holds besides its layers.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header<'t> {
    /// Input shape (rows, cols).
    pub input: (u16, u16),
    /// Training preprocessing.
    pub preprocess: PreprocessSettings,
    /// Colour-tree name (at most 32 bytes).
    pub tree: &'t str,
    /// Provenance text (at most 65535 bytes).
    pub provenance: &'t str,
    /// Whether the layers are int8 (each with weights carries a [`QuantSpec`]).
    pub int8: bool,
}

/// Bytes [`encode`] writes for these layers.
pub fn encoded_len(header: &Header<'_>, layers: &[LayerSpec<'_>]) -> usize {
    let weights: usize = layers.iter().map(spec_bytes).sum();
    HEADER_LEN
        + header.provenance.len().next_multiple_of(4)
        + layers.len() * RECORD_LEN
        + weights
        + 4
}

/// Writes a model file into `out` (at least [`encoded_len`] bytes) and returns its length. The
/// result is checked with [`Model::parse`], so an inconsistent model is an error here already.
pub fn encode(
    header: &Header<'_>,
    layers: &[LayerSpec<'_>],
    out: &mut [u8],
) -> Result<usize, NnError> {
    let len = encoded_len(header, layers);
    if out.len() < len || header.tree.len() > 32 || header.provenance.len() > u16::MAX as usize {
        return Err(NnError::Truncated {
            needed: len,
            got: out.len(),
        });
    }
    if layers.len() > MAX_LAYERS {
        return Err(NnError::TooManyLayers(layers.len()));
    }
    let out = &mut out[..len];
    out.fill(0);
    out[..8].copy_from_slice(&MAGIC);
    out[8..10].copy_from_slice(&VERSION.to_le_bytes());
    out[10] = if header.int8 {
        PRECISION_INT8
    } else {
        PRECISION_F32
    };
    out[11] = layers.len() as u8;
    out[12..16].copy_from_slice(&(len as u32).to_le_bytes());
    out[16..18].copy_from_slice(&header.input.0.to_le_bytes());
    out[18..20].copy_from_slice(&header.input.1.to_le_bytes());
    let p = header.preprocess;
    out[20..24].copy_from_slice(&[p.grid_width, p.grid_height, p.blur, p.threshold]);
    if let Some(r) = p.roi {
        for (at, v) in [60, 62, 64, 66]
            .into_iter()
            .zip([r.x, r.y, r.width, r.height])
        {
            let v = u16::try_from(v).map_err(|_| NnError::BadShape { index: 0 })?;
            out[at..at + 2].copy_from_slice(&v.to_le_bytes());
        }
    }
    out[24..24 + header.tree.len()].copy_from_slice(header.tree.as_bytes());
    out[56..58].copy_from_slice(&(header.provenance.len() as u16).to_le_bytes());
    out[HEADER_LEN..HEADER_LEN + header.provenance.len()]
        .copy_from_slice(header.provenance.as_bytes());
    let records = HEADER_LEN + header.provenance.len().next_multiple_of(4);
    let mut offset = records + layers.len() * RECORD_LEN;
    for (i, l) in layers.iter().enumerate() {
        let (code, a, b) = match l.kind {
            LayerKind::Dense { inputs, outputs } => (1u8, inputs, outputs),
            LayerKind::Conv1d { kernel, filters } => (2, kernel, filters),
            LayerKind::MaxPoolRows { pool } => (3, pool, 0),
            LayerKind::Flatten => (4, 0, 0),
        };
        let wlen = spec_bytes(l);
        let r = &mut out[records + i * RECORD_LEN..records + (i + 1) * RECORD_LEN];
        r[0] = code;
        r[1] = l.activation.code();
        r[4..8].copy_from_slice(&a.to_le_bytes());
        r[8..12].copy_from_slice(&b.to_le_bytes());
        r[16..20].copy_from_slice(&(if wlen > 0 { offset as u32 } else { 0 }).to_le_bytes());
        r[20..24].copy_from_slice(&(wlen as u32).to_le_bytes());
        let blob = &mut out[offset..offset + wlen];
        match l.quant {
            Some(q) => {
                let mut at = 0;
                let mut put = |b: &[u8]| {
                    blob[at..at + b.len()].copy_from_slice(b);
                    at += b.len();
                };
                put(&q.input_zero_point.to_le_bytes());
                put(&q.output_zero_point.to_le_bytes());
                put(&q.output_scale.to_le_bytes());
                put(&q.requant_zero_point.to_le_bytes());
                for v in q.bias.iter().chain(q.multiplier).chain(q.shift) {
                    put(&v.to_le_bytes());
                }
                if let Some(lut) = q.lut {
                    for &v in lut {
                        put(&[v as u8]);
                    }
                }
                for &v in q.weights {
                    put(&[v as u8]);
                }
            }
            None => {
                for (k, v) in l.kernel.iter().chain(l.bias).enumerate() {
                    blob[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        offset += wlen;
    }
    let crc = crc32(&out[..len - 4]);
    out[len - 4..].copy_from_slice(&crc.to_le_bytes());
    Model::parse(out)?;
    Ok(len)
}
