//! A small read-only HDF5 reader: what h5py writes for Keras weights, and not much more.
//!
//! Supported:
//! - superblock versions 0–3 (searched at 0, 512, 1024, … for files with a user block), 2-, 4-
//!   and 8-byte offsets and lengths;
//! - object headers version 1 and 2, with continuation blocks;
//! - groups: old-style symbol tables (v1 B-tree of symbol nodes + local heap) and new-style
//!   compact link messages (hard links; soft and external links are skipped);
//! - datasets of IEEE `f32` (little- or big-endian) with compact, contiguous or chunked storage
//!   (v1 B-tree index, or the layout-v4 single-chunk index), unfiltered only;
//! - attributes of fixed-length or variable-length strings (global heap), scalar or 1-D.
//!
//! Not supported, and reported as errors: dense link or attribute storage (fractal heaps),
//! compressed or otherwise filtered datasets, the other layout-v4 chunk indexes, shared
//! (committed) datatypes, other datatypes.
//!
//! Every read is bounds-checked and every allocation is bounded by the input's size: any bytes
//! give a value or an error, never a panic. Checksums (superblock v2+, object header v2) are not
//! verified.

//!
//! The reader follows the file's structure: the superblock and the [`File`] and [`Object`]
//! handles here; `header` — object headers and their messages; `tree` — B-trees and heaps;
//! `group`, `attribute`, `dataset` — what an object is read as.

mod attribute;
mod dataset;
mod group;
mod header;
#[cfg(test)]
mod tests;
mod tree;

use anyhow::{Context, Result, anyhow, bail, ensure};

const SIGNATURE: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// Message types.
const MSG_DATASPACE: u16 = 0x01;
const MSG_LINK_INFO: u16 = 0x02;
const MSG_DATATYPE: u16 = 0x03;
const MSG_LINK: u16 = 0x06;
const MSG_LAYOUT: u16 = 0x08;
const MSG_FILTERS: u16 = 0x0B;
const MSG_ATTRIBUTE: u16 = 0x0C;
const MSG_CONTINUATION: u16 = 0x10;
const MSG_SYMBOL_TABLE: u16 = 0x11;
const MSG_ATTRIBUTE_INFO: u16 = 0x15;

/// Continuation blocks followed per object header, at most (a loop guard).
const MAX_BLOCKS: usize = 4096;

/// A little-endian reader over a byte slice; every read is checked.
#[derive(Clone, Copy)]
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(data: &'a [u8]) -> Self {
        Cursor { data, pos: 0 }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| anyhow!("truncated structure"))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn skip(&mut self, n: usize) -> Result<()> {
        self.take(n).map(|_| ())
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16> {
        Ok(self.uint(2)? as u16)
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(self.uint(4)? as u32)
    }

    /// An unsigned little-endian integer of `n` ≤ 8 bytes.
    fn uint(&mut self, n: u8) -> Result<u64> {
        ensure!(n <= 8, "integer of {n} bytes");
        Ok(self
            .take(n as usize)?
            .iter()
            .rev()
            .fold(0u64, |v, &b| (v << 8) | b as u64))
    }

    fn expect(&mut self, sig: &[u8; 4], what: &str) -> Result<()> {
        if self.take(4)? != sig {
            bail!("{what}: bad signature (expected `{}`)", sig.escape_ascii());
        }
        Ok(())
    }
}

/// A parsed HDF5 file borrowing its bytes.
pub struct File<'a> {
    data: &'a [u8],
    base: u64,
    offset_size: u8,
    length_size: u8,
    root: u64,
}

/// One header message of an object.
#[derive(Clone, Copy)]
struct Message<'a> {
    kind: u16,
    flags: u8,
    data: &'a [u8],
}

/// A group or dataset: its path and its header messages.
pub struct Object<'f, 'a> {
    file: &'f File<'a>,
    path: String,
    messages: Vec<Message<'a>>,
}

/// An attribute as stored: datatype, dimensions (`None`: no elements) and data bytes.
struct RawAttribute<'a> {
    dtype: Datatype,
    dims: Option<Vec<u64>>,
    data: &'a [u8],
}

/// A datatype, as far as this reader cares.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Datatype {
    /// IEEE 754 binary32.
    F32 {
        big_endian: bool,
    },
    FixedString {
        size: usize,
        space_padded: bool,
    },
    VlenString {
        size: usize,
    },
    Other {
        class: u8,
        size: usize,
    },
}

impl<'a> File<'a> {
    /// Parses the superblock of an HDF5 file.
    pub fn parse(data: &'a [u8]) -> Result<File<'a>> {
        let mut at = 0usize;
        while data.get(at..at + 8) != Some(SIGNATURE) {
            at = if at == 0 { 512 } else { at * 2 };
            if at >= data.len() {
                bail!("not an HDF5 file (no superblock signature)");
            }
        }
        let mut c = Cursor::new(data);
        c.pos = at + 8;
        let sb = (|| -> Result<File<'a>> {
            let version = c.u8()?;
            let (o, l);
            let (base, root);
            match version {
                0 | 1 => {
                    c.skip(4)?; // free-space, root group and shared-header versions, reserved
                    o = c.u8()?;
                    l = c.u8()?;
                    c.skip(1 + 4 + 4)?; // reserved, group K values, consistency flags
                    if version == 1 {
                        c.skip(4)?; // indexed storage K, reserved
                    }
                    check_sizes(o, l)?;
                    base = c.uint(o)?;
                    c.skip(3 * o as usize)?; // free space, end of file, driver info
                    c.skip(o as usize)?; // root entry: link name offset
                    root = c.uint(o)?;
                }
                2 | 3 => {
                    o = c.u8()?;
                    l = c.u8()?;
                    c.skip(1)?; // consistency flags
                    check_sizes(o, l)?;
                    base = c.uint(o)?;
                    c.skip(2 * o as usize)?; // superblock extension, end of file
                    root = c.uint(o)?;
                }
                v => bail!("superblock version {v} is not supported"),
            }
            Ok(File {
                data,
                base,
                offset_size: o,
                length_size: l,
                root,
            })
        })();
        sb.context("bad HDF5 superblock")
    }

    /// The root group.
    pub fn root(&self) -> Result<Object<'_, 'a>> {
        self.object(self.root, String::from("/"))
    }

    /// The object at an absolute path (`a/b/c`, leading `/` optional).
    pub fn open(&self, path: &str) -> Result<Object<'_, 'a>> {
        self.root()?.open(path)
    }

    fn undefined(&self, addr: u64) -> bool {
        let bits = 8 * self.offset_size as u32;
        addr == if bits == 64 {
            u64::MAX
        } else {
            (1u64 << bits) - 1
        }
    }

    /// The bytes from a file address to the end of the file.
    fn cursor(&self, addr: u64) -> Result<Cursor<'a>> {
        let at = self
            .base
            .checked_add(addr)
            .and_then(|a| usize::try_from(a).ok())
            .filter(|&a| a <= self.data.len())
            .ok_or_else(|| anyhow!("address {addr:#x} is outside the file"))?;
        let mut c = Cursor::new(self.data);
        c.pos = at;
        Ok(c)
    }

    /// `len` bytes at a file address.
    fn slice(&self, addr: u64, len: u64) -> Result<&'a [u8]> {
        let len = usize::try_from(len).map_err(|_| anyhow!("length {len} is too large"))?;
        self.cursor(addr)?
            .take(len)
            .with_context(|| format!("{len} bytes at {addr:#x} run past the end of the file"))
    }

    fn addr(&self, c: &mut Cursor<'_>) -> Result<u64> {
        c.uint(self.offset_size)
    }

    fn length(&self, c: &mut Cursor<'_>) -> Result<u64> {
        c.uint(self.length_size)
    }

    fn object(&self, addr: u64, path: String) -> Result<Object<'_, 'a>> {
        let messages = self
            .messages(addr)
            .with_context(|| format!("`{path}`: bad object header at {addr:#x}"))?;
        Ok(Object {
            file: self,
            path,
            messages,
        })
    }
}

fn check_sizes(o: u8, l: u8) -> Result<()> {
    ensure!(
        matches!(o, 2 | 4 | 8) && matches!(l, 2 | 4 | 8),
        "offset size {o} / length size {l} is not 2, 4 or 8"
    );
    Ok(())
}

fn utf8(b: &[u8]) -> Result<String> {
    String::from_utf8(b.to_vec()).map_err(|_| anyhow!("string is not UTF-8"))
}

fn count(dims: &[u64]) -> Option<u64> {
    dims.iter().try_fold(1u64, |n, &d| n.checked_mul(d))
}
