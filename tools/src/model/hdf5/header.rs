//! Object headers: their messages (versions 1 and 2, with continuation blocks), and the
//! datatype and dataspace messages decoded.

use std::collections::HashSet;

use anyhow::{Result, bail, ensure};

use super::{Cursor, Datatype, File, MAX_BLOCKS, MSG_CONTINUATION, Message};

impl<'a> File<'a> {
    /// All header messages of the object header at `addr`, continuation blocks included.
    pub(super) fn messages(&self, addr: u64) -> Result<Vec<Message<'a>>> {
        let mut out = Vec::new();
        let mut blocks = Vec::new();
        let mut c = self.cursor(addr)?;
        let v2 = c.data.get(c.pos..c.pos + 4) == Some(b"OHDR");
        let mut flags = 0;
        if v2 {
            c.skip(4)?;
            ensure!(c.u8()? == 2, "object header version is not 2");
            flags = c.u8()?;
            if flags & 0x20 != 0 {
                c.skip(16)?; // times
            }
            if flags & 0x10 != 0 {
                c.skip(4)?; // attribute storage phase change
            }
            let size = c.uint(1 << (flags & 3))?;
            let chunk = c.take(usize::try_from(size)?)?;
            self.messages_v2(chunk, flags, &mut out, &mut blocks)?;
        } else {
            ensure!(c.u8()? == 1, "unknown object header version");
            c.skip(1 + 2 + 4)?; // reserved, message count, reference count
            let size = c.u32()?;
            c.skip(4)?; // alignment
            let chunk = c.take(size as usize)?;
            self.messages_v1(chunk, &mut out, &mut blocks)?;
        }
        let mut seen = HashSet::new();
        let mut i = 0;
        while i < blocks.len() {
            let (at, len) = blocks[i];
            i += 1;
            ensure!(
                i <= MAX_BLOCKS && seen.insert(at),
                "continuation blocks loop"
            );
            let block = self.slice(at, len)?;
            if v2 {
                let mut b = Cursor::new(block);
                b.expect(b"OCHK", "continuation block")?;
                let body = b.take(block.len().saturating_sub(8))?;
                self.messages_v2(body, flags, &mut out, &mut blocks)?;
            } else {
                self.messages_v1(block, &mut out, &mut blocks)?;
            }
        }
        Ok(out)
    }

    pub(super) fn messages_v1(
        &self,
        chunk: &'a [u8],
        out: &mut Vec<Message<'a>>,
        blocks: &mut Vec<(u64, u64)>,
    ) -> Result<()> {
        let mut c = Cursor::new(chunk);
        while c.remaining() >= 8 {
            let kind = c.u16()?;
            let size = c.u16()?;
            let flags = c.u8()?;
            c.skip(3)?;
            let data = c.take(size as usize)?;
            self.push_message(Message { kind, flags, data }, out, blocks)?;
        }
        Ok(())
    }

    pub(super) fn messages_v2(
        &self,
        chunk: &'a [u8],
        header_flags: u8,
        out: &mut Vec<Message<'a>>,
        blocks: &mut Vec<(u64, u64)>,
    ) -> Result<()> {
        let order = header_flags & 0x04 != 0;
        let head = if order { 6 } else { 4 };
        let mut c = Cursor::new(chunk);
        while c.remaining() >= head {
            let kind = c.u8()? as u16;
            let size = c.u16()?;
            let flags = c.u8()?;
            if order {
                c.skip(2)?;
            }
            let data = c.take(size as usize)?;
            self.push_message(Message { kind, flags, data }, out, blocks)?;
        }
        Ok(())
    }

    pub(super) fn push_message(
        &self,
        m: Message<'a>,
        out: &mut Vec<Message<'a>>,
        blocks: &mut Vec<(u64, u64)>,
    ) -> Result<()> {
        if m.kind == MSG_CONTINUATION {
            let mut c = Cursor::new(m.data);
            let at = self.addr(&mut c)?;
            let len = self.length(&mut c)?;
            blocks.push((at, len));
        } else if m.kind != 0 {
            out.push(m);
        }
        Ok(())
    }
}

pub(super) fn datatype(data: &[u8]) -> Result<Datatype> {
    let mut c = Cursor::new(data);
    let class = c.u8()? & 0x0f;
    let bits = c.uint(3)? as u32;
    let size = c.u32()? as usize;
    Ok(match class {
        1 => {
            let offset = c.u16()?;
            let precision = c.u16()?;
            let layout = [c.u8()?, c.u8()?, c.u8()?, c.u8()?];
            let bias = c.u32()?;
            let order = (bits & 1) | (bits >> 5 & 2);
            let ieee32 = size == 4
                && offset == 0
                && precision == 32
                && layout == [23, 8, 0, 23]
                && bias == 127
                && (bits >> 8 & 0xff) == 31;
            if ieee32 && order < 2 {
                Datatype::F32 {
                    big_endian: order == 1,
                }
            } else {
                Datatype::Other { class, size }
            }
        }
        3 => Datatype::FixedString {
            size,
            space_padded: bits & 0x0f == 2,
        },
        9 if bits & 0x0f == 1 => Datatype::VlenString { size },
        _ => Datatype::Other { class, size },
    })
}

/// A dataspace's dimensions; `None` for the null dataspace (no elements).
pub(super) fn dataspace(data: &[u8], length_size: u8) -> Result<Option<Vec<u64>>> {
    let mut c = Cursor::new(data);
    let version = c.u8()?;
    let rank = c.u8()?;
    c.u8()?; // flags
    match version {
        1 => c.skip(5)?,
        2 => {
            if c.u8()? == 2 {
                return Ok(None);
            }
        }
        v => bail!("dataspace version {v} is not supported"),
    }
    (0..rank)
        .map(|_| c.uint(length_size))
        .collect::<Result<Vec<_>>>()
        .map(Some)
}
