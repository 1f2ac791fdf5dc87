//! Groups: an object's messages, its links (symbol tables or link messages) and the paths
//! through them.

use std::collections::HashSet;

use anyhow::{Context, Result, anyhow, bail, ensure};

use super::{Cursor, MSG_LINK, MSG_LINK_INFO, MSG_SYMBOL_TABLE, Message, Object, utf8};

impl<'f, 'a> Object<'f, 'a> {
    /// The object's path in the file.
    pub fn path(&self) -> &str {
        &self.path
    }

    pub(super) fn message(&self, kind: u16) -> Option<Message<'a>> {
        self.messages.iter().copied().find(|m| m.kind == kind)
    }

    pub(super) fn child_path(&self, name: &str) -> String {
        format!("{}/{name}", self.path.trim_end_matches('/'))
    }

    /// Whether the object is a group.
    pub fn is_group(&self) -> bool {
        self.messages
            .iter()
            .any(|m| matches!(m.kind, MSG_SYMBOL_TABLE | MSG_LINK | MSG_LINK_INFO))
    }

    /// The group's hard links, `(name, object header address)`, sorted by name.
    pub(super) fn links(&self) -> Result<Vec<(String, u64)>> {
        let f = self.file;
        let mut out = Vec::new();
        for m in &self.messages {
            let mut c = Cursor::new(m.data);
            match m.kind {
                MSG_SYMBOL_TABLE => {
                    let tree = f.addr(&mut c)?;
                    let heap = f.local_heap(f.addr(&mut c)?)?;
                    f.group_btree(tree, None, heap, &mut HashSet::new(), &mut out)?;
                }
                MSG_LINK => {
                    ensure!(c.u8()? == 1, "link message version is not 1");
                    let flags = c.u8()?;
                    let kind = if flags & 0x08 != 0 { c.u8()? } else { 0 };
                    if flags & 0x04 != 0 {
                        c.skip(8)?; // creation order
                    }
                    if flags & 0x10 != 0 {
                        c.skip(1)?; // character set
                    }
                    let len = c.uint(1 << (flags & 3))?;
                    let name = c.take(usize::try_from(len)?)?;
                    if kind == 0 {
                        let addr = f.addr(&mut c)?;
                        out.push((utf8(name)?, addr));
                    }
                }
                MSG_LINK_INFO => {
                    c.skip(1)?; // version
                    if c.u8()? & 1 != 0 {
                        c.skip(8)?; // maximum creation index
                    }
                    if !f.undefined(f.addr(&mut c)?) {
                        bail!("dense link storage (fractal heap) is not supported");
                    }
                }
                _ => {}
            }
        }
        out.sort();
        Ok(out)
    }

    /// The names of the group's members, sorted.
    pub fn members(&self) -> Result<Vec<String>> {
        let links = self
            .links()
            .with_context(|| format!("`{}`: cannot list the group", self.path))?;
        Ok(links.into_iter().map(|(n, _)| n).collect())
    }

    /// The member `name` of this group, or `None` if there is none.
    pub fn child(&self, name: &str) -> Result<Option<Object<'f, 'a>>> {
        let links = self
            .links()
            .with_context(|| format!("`{}`: cannot list the group", self.path))?;
        match links.into_iter().find(|(n, _)| n == name) {
            Some((_, addr)) => Ok(Some(self.file.object(addr, self.child_path(name))?)),
            None => Ok(None),
        }
    }

    /// The object at a path relative to this one (`a/b/c`).
    pub fn open(&self, path: &str) -> Result<Object<'f, 'a>> {
        let mut o = Object {
            file: self.file,
            path: self.path.clone(),
            messages: self.messages.clone(),
        };
        for part in path.split('/').filter(|p| !p.is_empty()) {
            o = o
                .child(part)?
                .ok_or_else(|| anyhow!("`{}` not found", o.child_path(part)))?;
        }
        Ok(o)
    }
}
