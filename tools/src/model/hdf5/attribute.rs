//! Attributes: string attributes (fixed-length or variable-length in the global heap), scalar
//! or 1-D.

use std::collections::HashMap;
use std::collections::hash_map::Entry;

use anyhow::{Context, Result, anyhow, bail, ensure};

use super::header::{dataspace, datatype};
use super::{
    Cursor, Datatype, MSG_ATTRIBUTE, MSG_ATTRIBUTE_INFO, Object, RawAttribute, count, utf8,
};

impl<'f, 'a> Object<'f, 'a> {
    /// The raw attribute `name`.
    pub(super) fn attribute(&self, name: &str) -> Result<Option<RawAttribute<'a>>> {
        for m in self.messages.iter().filter(|m| m.kind == MSG_ATTRIBUTE) {
            let mut c = Cursor::new(m.data);
            let version = c.u8()?;
            let flags = c.u8()?;
            let name_len = c.u16()? as usize;
            let type_len = c.u16()? as usize;
            let space_len = c.u16()? as usize;
            let pad = |n: usize| {
                if version == 1 {
                    n.next_multiple_of(8)
                } else {
                    n
                }
            };
            match version {
                1 | 2 => {}
                3 => c.skip(1)?, // character set
                v => bail!("attribute message version {v} is not supported"),
            }
            let raw_name = c.take(pad(name_len))?;
            let here = raw_name[..name_len.min(raw_name.len())]
                .split(|&b| b == 0)
                .next()
                .unwrap_or_default();
            if here != name.as_bytes() {
                continue;
            }
            ensure!(flags & 3 == 0, "shared attribute datatype or dataspace");
            let dt = datatype(c.take(pad(type_len))?)?;
            let space = dataspace(c.take(pad(space_len))?, self.file.length_size)?;
            return Ok(Some(RawAttribute {
                dtype: dt,
                dims: space,
                data: &m.data[c.pos..],
            }));
        }
        if let Some(info) = self.message(MSG_ATTRIBUTE_INFO) {
            let mut c = Cursor::new(info.data);
            c.skip(1)?;
            if c.u8()? & 1 != 0 {
                c.skip(2)?;
            }
            if !self.file.undefined(self.file.addr(&mut c)?) {
                bail!("dense attribute storage (fractal heap) is not supported");
            }
        }
        Ok(None)
    }

    /// The string attribute `name` as a list (one element for a scalar); `None` if there is no
    /// such attribute. An attribute with no elements, of any type, is an empty list.
    pub fn attr_strings(&self, name: &str) -> Result<Option<Vec<String>>> {
        self.attr_strings_inner(name)
            .with_context(|| format!("`{}`: attribute `{name}`", self.path))
    }

    pub(super) fn attr_strings_inner(&self, name: &str) -> Result<Option<Vec<String>>> {
        let Some(RawAttribute {
            dtype: dt,
            dims: space,
            data,
        }) = self.attribute(name)?
        else {
            return Ok(None);
        };
        let n = match &space {
            None => 0,
            Some(dims) => count(dims).ok_or_else(|| anyhow!("too many elements"))?,
        };
        if n == 0 {
            return Ok(Some(Vec::new()));
        }
        let size = match dt {
            Datatype::FixedString { size, .. } | Datatype::VlenString { size } => size,
            other => bail!("not a string ({other:?})"),
        };
        ensure!(size > 0, "zero-sized string elements");
        let n = usize::try_from(n)?;
        let bytes = n
            .checked_mul(size)
            .filter(|&b| b <= data.len())
            .ok_or_else(|| anyhow!("{n} elements of {size} bytes run past the message"))?;
        let mut heaps: HashMap<u64, HashMap<u16, &[u8]>> = HashMap::new();
        let mut out = Vec::with_capacity(n);
        for e in data[..bytes].chunks_exact(size) {
            let s = match dt {
                Datatype::FixedString { space_padded, .. } => {
                    let s = e.split(|&b| b == 0).next().unwrap_or_default();
                    let keep = if space_padded {
                        s.len() - s.iter().rev().take_while(|&&b| b == b' ').count()
                    } else {
                        s.len()
                    };
                    &s[..keep]
                }
                _ => {
                    let mut c = Cursor::new(e);
                    let len = c.u32()? as usize;
                    let heap = self.file.addr(&mut c)?;
                    let index = c.u32()?;
                    if len == 0 {
                        &[][..]
                    } else {
                        let objects = match heaps.entry(heap) {
                            Entry::Occupied(e) => e.into_mut(),
                            Entry::Vacant(e) => e.insert(self.file.global_heap(heap)?),
                        };
                        let obj = u16::try_from(index)
                            .ok()
                            .and_then(|i| objects.get(&i))
                            .ok_or_else(|| anyhow!("global heap object {index} is missing"))?;
                        obj.get(..len)
                            .ok_or_else(|| anyhow!("string of {len} bytes in a shorter object"))?
                    }
                }
            };
            out.push(utf8(s)?);
        }
        Ok(Some(out))
    }

    /// The scalar (or single-element) string attribute `name`, `None` if there is none.
    pub fn attr_string(&self, name: &str) -> Result<Option<String>> {
        match self.attr_strings(name)? {
            None => Ok(None),
            Some(v) if v.len() == 1 => Ok(v.into_iter().next()),
            Some(v) => bail!(
                "`{}`: attribute `{name}` has {} strings, expected one",
                self.path,
                v.len()
            ),
        }
    }
}
