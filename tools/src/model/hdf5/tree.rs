//! B-trees and heaps: the v1 group B-tree of symbol nodes over a local heap, the global heap
//! of variable-length strings, and the v1 chunk B-tree.

use std::collections::{HashMap, HashSet};

use anyhow::{Result, anyhow, ensure};

use super::{Cursor, File, utf8};

/// The two kinds of v1 B-tree node.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Node {
    Group = 0,
    Chunk = 1,
}

impl<'a> File<'a> {
    /// Reads the header of a v1 B-tree node of `kind` at `addr`, expected at `level` (any
    /// level for the root), and refuses a node reached twice. Returns a cursor at its first
    /// key, its level and its number of entries.
    fn btree_node(
        &self,
        addr: u64,
        level: Option<u8>,
        kind: Node,
        seen: &mut HashSet<u64>,
    ) -> Result<(Cursor<'a>, u8, u16)> {
        let what = match kind {
            Node::Group => "group",
            Node::Chunk => "chunk",
        };
        ensure!(seen.insert(addr), "B-tree node {addr:#x} is reached twice");
        let mut c = self.cursor(addr)?;
        c.expect(b"TREE", &format!("{what} B-tree node"))?;
        ensure!(c.u8()? == kind as u8, "B-tree node is not a {what} node");
        let node_level = c.u8()?;
        ensure!(
            level.is_none_or(|l| l == node_level),
            "B-tree node level {node_level} where {level:?} was expected"
        );
        let entries = c.u16()?;
        c.skip(2 * self.offset_size as usize)?; // siblings
        Ok((c, node_level, entries))
    }

    /// The data segment of a local heap.
    pub(super) fn local_heap(&self, addr: u64) -> Result<&'a [u8]> {
        let mut c = self.cursor(addr)?;
        c.expect(b"HEAP", "local heap")?;
        c.skip(4)?; // version, reserved
        let size = self.length(&mut c)?;
        self.length(&mut c)?; // free list
        let at = self.addr(&mut c)?;
        self.slice(at, size)
    }

    /// Walks a v1 B-tree of group nodes, collecting `(name, object header address)`.
    pub(super) fn group_btree(
        &self,
        addr: u64,
        level: Option<u8>,
        heap: &[u8],
        seen: &mut HashSet<u64>,
        out: &mut Vec<(String, u64)>,
    ) -> Result<()> {
        let (mut c, node_level, entries) = self.btree_node(addr, level, Node::Group, seen)?;
        let mut children = Vec::new();
        for _ in 0..entries {
            self.length(&mut c)?; // key
            children.push(self.addr(&mut c)?);
        }
        for child in children {
            if node_level > 0 {
                self.group_btree(child, Some(node_level - 1), heap, seen, out)?;
            } else {
                ensure!(
                    seen.insert(child),
                    "symbol node {child:#x} is reached twice"
                );
                self.symbol_node(child, heap, out)?;
            }
        }
        Ok(())
    }

    pub(super) fn symbol_node(
        &self,
        addr: u64,
        heap: &[u8],
        out: &mut Vec<(String, u64)>,
    ) -> Result<()> {
        let mut c = self.cursor(addr)?;
        c.expect(b"SNOD", "symbol table node")?;
        c.skip(2)?; // version, reserved
        let n = c.u16()?;
        for _ in 0..n {
            let name_at = self.addr(&mut c)?;
            let header = self.addr(&mut c)?;
            c.skip(4 + 4 + 16)?; // cache type, reserved, scratch pad
            let name = usize::try_from(name_at)
                .ok()
                .and_then(|at| heap.get(at..))
                .and_then(|s| s.iter().position(|&b| b == 0).map(|end| &s[..end]))
                .ok_or_else(|| anyhow!("link name at heap offset {name_at} is malformed"))?;
            out.push((utf8(name)?, header));
        }
        Ok(())
    }

    /// The objects of a global heap collection, by index.
    pub(super) fn global_heap(&self, addr: u64) -> Result<HashMap<u16, &'a [u8]>> {
        let mut c = self.cursor(addr)?;
        c.expect(b"GCOL", "global heap")?;
        c.skip(4)?; // version, reserved
        let size = self.length(&mut c)?;
        let collection = self.slice(addr, size)?;
        let mut c = Cursor::new(collection);
        c.skip(8 + self.length_size as usize)?;
        let mut objects = HashMap::new();
        while c.remaining() >= 8 + self.length_size as usize {
            let index = c.u16()?;
            if index == 0 {
                break; // free space
            }
            c.skip(2 + 4)?; // reference count, reserved
            let len = usize::try_from(self.length(&mut c)?)?;
            objects.insert(index, c.take(len)?);
            c.skip(len.next_multiple_of(8) - len).ok();
        }
        Ok(objects)
    }

    /// Walks a v1 B-tree of raw-data chunks, collecting `(offsets, stored size, address)`.
    pub(super) fn chunk_btree(
        &self,
        addr: u64,
        level: Option<u8>,
        dims: usize,
        seen: &mut HashSet<u64>,
        out: &mut Vec<(Vec<u64>, u32, u64)>,
    ) -> Result<()> {
        let (mut c, node_level, entries) = self.btree_node(addr, level, Node::Chunk, seen)?;
        for _ in 0..entries {
            let size = c.u32()?;
            let mask = c.u32()?;
            let offsets = (0..dims).map(|_| c.uint(8)).collect::<Result<Vec<_>>>()?;
            let child = self.addr(&mut c)?;
            if node_level > 0 {
                self.chunk_btree(child, Some(node_level - 1), dims, seen, out)?;
            } else {
                ensure!(mask == 0, "chunk at {child:#x} is filtered");
                out.push((offsets, size, child));
            }
        }
        Ok(())
    }
}
