//! Datasets: `f32` arrays in compact, contiguous or chunked storage.

use std::collections::HashSet;

use anyhow::{Context, Result, anyhow, bail, ensure};

use super::header::{dataspace, datatype};
use super::{
    Cursor, Datatype, MSG_DATASPACE, MSG_DATATYPE, MSG_FILTERS, MSG_LAYOUT, Object, count,
};

impl<'f, 'a> Object<'f, 'a> {
    /// Reads an `f32` dataset: its shape and its values in row-major order.
    pub fn read_f32(&self) -> Result<(Vec<usize>, Vec<f32>)> {
        self.read_f32_inner()
            .with_context(|| format!("`{}`: cannot read the dataset", self.path))
    }

    pub(super) fn read_f32_inner(&self) -> Result<(Vec<usize>, Vec<f32>)> {
        let f = self.file;
        let need = |kind, what| {
            self.message(kind)
                .ok_or_else(|| anyhow!("not a dataset (no {what} message)"))
        };
        let space = need(MSG_DATASPACE, "dataspace")?;
        let dtype = need(MSG_DATATYPE, "datatype")?;
        let layout = need(MSG_LAYOUT, "layout")?;
        ensure!(
            dtype.flags & 0x02 == 0,
            "shared datatypes are not supported"
        );
        let big_endian = match datatype(dtype.data)? {
            Datatype::F32 { big_endian } => big_endian,
            other => bail!("datatype {other:?} is not IEEE f32"),
        };
        if let Some(m) = self.message(MSG_FILTERS) {
            let n = m.data.get(1).copied().unwrap_or(0);
            ensure!(
                n == 0,
                "compressed or filtered datasets are not supported ({n} filters)"
            );
        }
        let dims = dataspace(space.data, f.length_size)?.unwrap_or_default();
        let n = count(&dims).ok_or_else(|| anyhow!("too many elements"))?;
        let bytes = n
            .checked_mul(4)
            .filter(|&b| b <= f.data.len() as u64)
            .ok_or_else(|| anyhow!("{n} elements cannot fit in the file"))?
            as usize;
        let mut c = Cursor::new(layout.data);
        let version = c.u8()?;
        ensure!(
            matches!(version, 3 | 4),
            "layout message version {version} is not supported"
        );
        let raw: Vec<u8> = match c.u8()? {
            0 => {
                let size = c.u16()? as usize;
                let data = c.take(size)?;
                ensure!(
                    size == bytes,
                    "compact data of {size} bytes, expected {bytes}"
                );
                data.to_vec()
            }
            1 => {
                let at = f.addr(&mut c)?;
                let size = f.length(&mut c)?;
                ensure!(!f.undefined(at) || bytes == 0, "no data was written");
                ensure!(
                    size >= bytes as u64,
                    "contiguous data of {size} bytes, expected {bytes}"
                );
                if bytes == 0 {
                    Vec::new()
                } else {
                    f.slice(at, bytes as u64)?.to_vec()
                }
            }
            2 => self.read_chunked(&mut c, version, &dims, bytes)?,
            class => bail!("layout class {class} is not supported"),
        };
        let values = raw
            .chunks_exact(4)
            .map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big_endian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                }
            })
            .collect();
        let shape = dims
            .iter()
            .map(|&d| usize::try_from(d))
            .collect::<Result<_, _>>()?;
        Ok((shape, values))
    }

    pub(super) fn read_chunked(
        &self,
        c: &mut Cursor<'_>,
        version: u8,
        dims: &[u64],
        bytes: usize,
    ) -> Result<Vec<u8>> {
        let f = self.file;
        let rank = dims.len();
        let (chunk, chunks) = if version == 3 {
            let ndims = c.u8()? as usize;
            ensure!(
                ndims == rank + 1,
                "chunk rank {ndims} for a rank-{rank} dataset"
            );
            let tree = f.addr(c)?;
            let chunk: Vec<u64> = (0..ndims)
                .map(|_| c.u32().map(u64::from))
                .collect::<Result<_>>()?;
            let mut chunks = Vec::new();
            if !f.undefined(tree) {
                f.chunk_btree(tree, None, ndims, &mut HashSet::new(), &mut chunks)?;
            }
            (chunk, chunks)
        } else {
            let flags = c.u8()?;
            let ndims = c.u8()? as usize;
            ensure!(
                ndims == rank + 1,
                "chunk rank {ndims} for a rank-{rank} dataset"
            );
            let width = c.u8()?;
            let chunk: Vec<u64> = (0..ndims).map(|_| c.uint(width)).collect::<Result<_>>()?;
            let index = c.u8()?;
            ensure!(
                index == 1,
                "chunk index type {index} is not supported (single chunk only)"
            );
            ensure!(flags & 0x02 == 0, "the chunk is filtered");
            let at = f.addr(c)?;
            let size = count(&chunk).ok_or_else(|| anyhow!("chunk too large"))?;
            (
                chunk,
                vec![(vec![0; ndims], size.min(u32::MAX as u64) as u32, at)],
            )
        };
        ensure!(
            chunk[rank] == 4,
            "chunk element size {} is not 4",
            chunk[rank]
        );
        let chunk = &chunk[..rank];
        ensure!(
            rank > 0 && chunk.iter().all(|&d| d > 0),
            "bad chunk dimensions {chunk:?}"
        );
        let chunk_bytes = count(chunk)
            .and_then(|n| n.checked_mul(4))
            .ok_or_else(|| anyhow!("chunk too large"))?;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let mut out = vec![0u8; bytes];
        let mut covered = 0u64;
        let mut seen = HashSet::new();
        for (offsets, size, at) in chunks {
            let o = &offsets[..rank];
            ensure!(
                o.iter()
                    .zip(chunk)
                    .zip(dims)
                    .all(|((&o, &c), &d)| o % c == 0 && o < d),
                "chunk offsets {o:?} are out of place"
            );
            ensure!(seen.insert(o.to_vec()), "chunk {o:?} is stored twice");
            ensure!(size as u64 >= chunk_bytes, "chunk {o:?} has {size} bytes");
            let src = f.slice(at, chunk_bytes)?;
            // The in-range part of the chunk: `ext[k]` along each axis, rows along the last.
            let ext: Vec<u64> = (0..rank).map(|k| chunk[k].min(dims[k] - o[k])).collect();
            let run = ext[rank - 1] as usize * 4;
            let mut idx = vec![0u64; rank - 1];
            'rows: loop {
                let (mut s, mut d) = (0u64, 0u64);
                for k in 0..rank {
                    let j = idx.get(k).copied().unwrap_or(0);
                    s = s * chunk[k] + j;
                    d = d * dims[k] + o[k] + j;
                }
                let (s, d) = (s as usize * 4, d as usize * 4);
                out[d..d + run].copy_from_slice(&src[s..s + run]);
                covered += ext[rank - 1];
                // Next row: an odometer over the leading axes.
                let mut k = rank - 1;
                loop {
                    if k == 0 {
                        break 'rows;
                    }
                    k -= 1;
                    idx[k] += 1;
                    if idx[k] < ext[k] {
                        break;
                    }
                    idx[k] = 0;
                }
            }
        }
        ensure!(
            covered * 4 == bytes as u64,
            "chunks cover {covered} of {} elements",
            bytes / 4
        );
        Ok(out)
    }
}
