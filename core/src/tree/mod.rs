//! Colour trees: the small learned decision trees that classify one pixel's (H, S, V) bytes as
//! line or not line, one tree per tape colour.
//!
//! - [`Tree`] — a validated tree (at most [`MAX_NODES`] nodes), evaluated per pixel.
//! - [`TreeSet`] — up to [`MAX_TREES`] colours, parsed from the JSON of `docs/preprocessing.md`
//!   (`{"name": ..., "nodes": [...]}` or `{"colors": [...]}`) with `serde-json-core`.
//! - [`ColorSelector`] — which colour to follow: one by name, or `auto` with hysteresis.

mod json;
mod select;

use core::fmt;

pub use select::{ColorSelector, Follow};

/// Most nodes a tree may have (a full tree of depth 5).
pub const MAX_NODES: usize = 63;
/// Most colours a [`TreeSet`] holds.
pub const MAX_TREES: usize = 8;
/// Longest colour name, in bytes.
pub const MAX_NAME: usize = 32;

/// A colour name.
pub type Name = heapless::String<MAX_NAME>;

/// The HSV channel a split compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    /// Hue, 0..=179.
    H,
    /// Saturation, 0..=255.
    S,
    /// Value, 0..=255.
    V,
}

impl Channel {
    /// Index into an `[h, s, v]` triple.
    pub const fn index(self) -> usize {
        match self {
            Channel::H => 0,
            Channel::S => 1,
            Channel::V => 2,
        }
    }
}

/// One node of a validated tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Node {
    /// Go to `left` when `hsv[channel] <= le`, else to `right`.
    Split {
        /// Channel compared.
        channel: Channel,
        /// Threshold (inclusive on the left).
        le: u8,
        /// Node index taken when `value <= le`.
        left: u8,
        /// Node index taken otherwise.
        right: u8,
    },
    /// A decision: `true` = line.
    Leaf(bool),
}

/// A validated colour tree: every index in range, every node reached exactly once from the root,
/// so evaluation always ends in a leaf within `depth` steps.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tree {
    name: Name,
    nodes: heapless::Vec<Node, MAX_NODES>,
    depth: u8,
    /// The nodes as `[channel, le, left, right]`, for a branch-free walk: a leaf becomes a split
    /// on H with `le = 255` whose children are itself, so every walk takes exactly `depth` steps.
    flat: [[u8; 4]; 64],
    /// Bit `i` set when node `i` is a leaf saying "line".
    line_leaves: u64,
    /// Bit `c` set when some split compares channel `c` (0 = H, 1 = S, 2 = V).
    channels: u8,
}

impl Tree {
    /// Builds a tree from nodes (node 0 = root) after validating its structure.
    pub fn new(name: &str, nodes: &[Node]) -> Result<Tree, TreeError> {
        let mut tree_name = Name::new();
        tree_name
            .push_str(name)
            .map_err(|_| TreeError::NameTooLong)?;
        let err = |node: usize, problem| TreeError::Invalid {
            tree: tree_name.clone(),
            node: node as u8,
            problem,
        };
        if nodes.is_empty() {
            return Err(err(0, Problem::NoNodes));
        }
        let nodes: heapless::Vec<Node, MAX_NODES> =
            heapless::Vec::from_slice(nodes).map_err(|_| TreeError::TooManyNodes {
                tree: tree_name.clone(),
                count: nodes.len(),
            })?;
        // Every node but the root must have exactly one parent and be reachable from the root.
        let mut parent = [u8::MAX; MAX_NODES];
        let mut depth = [0u8; MAX_NODES];
        let mut stack: heapless::Vec<u8, MAX_NODES> = heapless::Vec::new();
        let mut reached = 1usize;
        let mut max_depth = 0u8;
        // The root was checked present above; pushing onto an empty vector cannot fail.
        let _ = stack.push(0);
        while let Some(i) = stack.pop() {
            let i = i as usize;
            if let Node::Split { left, right, .. } = nodes[i] {
                for (field, child) in [("left", left), ("right", right)] {
                    let c = child as usize;
                    if c >= nodes.len() {
                        return Err(err(
                            i,
                            Problem::IndexOutOfRange {
                                field,
                                index: child,
                                len: nodes.len() as u8,
                            },
                        ));
                    }
                    if c == 0 || parent[c] != u8::MAX {
                        return Err(err(
                            i,
                            Problem::SharedChild {
                                field,
                                index: child,
                            },
                        ));
                    }
                    parent[c] = i as u8;
                    depth[c] = depth[i] + 1;
                    max_depth = max_depth.max(depth[c]);
                    reached += 1;
                    // At most MAX_NODES nodes are ever pushed (each has one parent).
                    let _ = stack.push(child);
                }
            }
        }
        if reached != nodes.len() {
            let orphan = (1..nodes.len())
                .find(|&i| parent[i] == u8::MAX)
                .unwrap_or(0);
            return Err(err(orphan, Problem::Unreachable));
        }
        let mut flat = [[0u8; 4]; 64];
        let mut line_leaves = 0u64;
        let mut channels = 0u8;
        for (i, (f, n)) in flat.iter_mut().zip(&nodes).enumerate() {
            *f = match *n {
                Node::Split {
                    channel,
                    le,
                    left,
                    right,
                } => {
                    channels |= 1 << channel.index();
                    [channel.index() as u8, le, left, right]
                }
                Node::Leaf(line) => {
                    line_leaves |= (line as u64) << i;
                    [0, u8::MAX, i as u8, i as u8]
                }
            };
        }
        Ok(Tree {
            name: tree_name,
            nodes,
            depth: max_depth,
            flat,
            line_leaves,
            channels,
        })
    }

    /// The colour name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The nodes, root first.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// Longest root-to-leaf path, in splits.
    pub fn depth(&self) -> usize {
        self.depth as usize
    }

    /// Whether some split compares channel `c` (0 = H, 1 = S, 2 = V); the preprocessor skips
    /// computing channels no tree reads.
    pub fn uses_channel(&self, c: usize) -> bool {
        self.channels >> c & 1 == 1
    }

    /// Classifies one pixel given as `[h, s, v]` (OpenCV 8-bit scale): `true` = line.
    #[inline(always)]
    pub fn classify(&self, [h, s, v]: [u8; 3]) -> bool {
        let hsv = [h, s, v, 0];
        let mut i = 0usize;
        // Exactly `depth` steps; leaves loop onto themselves. Indices were validated, and the
        // masks keep every access in bounds without a check.
        for _ in 0..self.depth {
            let [ch, le, left, right] = self.flat[i & 63];
            i = if hsv[ch as usize & 3] <= le {
                left
            } else {
                right
            } as usize;
        }
        self.line_leaves >> (i & 63) & 1 == 1
    }
}

/// Name, node count and depth; the nodes are [`Tree::nodes`].
#[cfg(feature = "defmt")]
impl defmt::Format for Tree {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(
            f,
            "tree `{=str}`: {=usize} nodes, depth {=u8}",
            self.name.as_str(),
            self.nodes.len(),
            self.depth
        );
    }
}

/// Several colour trees, one per tape colour, with distinct names.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TreeSet {
    trees: heapless::Vec<Tree, MAX_TREES>,
}

impl TreeSet {
    /// An empty set.
    pub const fn new() -> TreeSet {
        TreeSet {
            trees: heapless::Vec::new(),
        }
    }

    /// Parses the JSON of `docs/preprocessing.md`: one tree, or `{"colors": [tree, ...]}`.
    pub fn from_json(json: &[u8]) -> Result<TreeSet, TreeError> {
        json::parse(json)
    }

    /// Adds a tree; a duplicate name or a full set is an error and the tree is handed back.
    // Handing the tree back (no allocator to box it in) makes the error large by design.
    #[allow(clippy::result_large_err)]
    pub fn push(&mut self, tree: Tree) -> Result<(), (Tree, TreeError)> {
        if self.get(tree.name()).is_some() {
            let e = TreeError::DuplicateName(tree.name.clone());
            return Err((tree, e));
        }
        self.trees
            .push(tree)
            .map_err(|t| (t, TreeError::TooManyTrees))
    }

    /// The trees, in file order.
    pub fn trees(&self) -> &[Tree] {
        &self.trees
    }

    /// The tree named `name` and its index.
    pub fn get(&self, name: &str) -> Option<(usize, &Tree)> {
        self.trees
            .iter()
            .enumerate()
            .find(|(_, t)| t.name() == name)
    }

    /// Number of colours.
    pub fn len(&self) -> usize {
        self.trees.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.trees.is_empty()
    }
}

/// What is wrong with one node of a tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Problem {
    /// The tree has no nodes.
    NoNodes,
    /// A split lacks a field (`channel`, `le`, `left` or `right`).
    MissingField(&'static str),
    /// A node has both split fields and `line`, or neither.
    NotSplitNorLeaf,
    /// A child index points past the last node.
    IndexOutOfRange {
        /// `left` or `right`.
        field: &'static str,
        /// The index given.
        index: u8,
        /// Number of nodes.
        len: u8,
    },
    /// A child is the root or already has a parent (a cycle or a shared subtree).
    SharedChild {
        /// `left` or `right`.
        field: &'static str,
        /// The index given.
        index: u8,
    },
    /// The node is not reachable from the root.
    Unreachable,
}

/// Why a tree or tree file was rejected.
#[derive(Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum TreeError {
    /// The JSON is malformed or has a field of the wrong type (serde-json-core's message).
    Json(serde_json_core::de::Error),
    /// A tree's structure is invalid.
    Invalid {
        /// Colour name.
        tree: Name,
        /// Node index.
        node: u8,
        /// What is wrong.
        problem: Problem,
    },
    /// More than [`MAX_NODES`] nodes.
    TooManyNodes {
        /// Colour name.
        tree: Name,
        /// Nodes given.
        count: usize,
    },
    /// More than [`MAX_TREES`] colours.
    TooManyTrees,
    /// Two colours share a name.
    DuplicateName(Name),
    /// A name is longer than [`MAX_NAME`] bytes.
    NameTooLong,
    /// A file with no colours.
    Empty,
    /// Tree number `index` of the file has no `name`.
    MissingName {
        /// Position in the file.
        index: usize,
    },
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::NoNodes => write!(f, "the tree has no nodes"),
            Problem::MissingField(field) => write!(f, "split node lacks `{field}`"),
            Problem::NotSplitNorLeaf => write!(
                f,
                "a node needs either `channel`, `le`, `left`, `right` or only `line`"
            ),
            Problem::IndexOutOfRange { field, index, len } => {
                write!(f, "`{field}` = {index} is out of range ({len} nodes)")
            }
            Problem::SharedChild { field, index } => write!(
                f,
                "`{field}` = {index} points at the root or at a node that already has a parent"
            ),
            Problem::Unreachable => write!(f, "not reachable from the root"),
        }
    }
}

impl fmt::Display for TreeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TreeError::Json(e) => write!(f, "tree JSON: {e}"),
            TreeError::Invalid {
                tree,
                node,
                problem,
            } => write!(f, "tree \"{tree}\": node {node}: {problem}"),
            TreeError::TooManyNodes { tree, count } => {
                write!(
                    f,
                    "tree \"{tree}\" has {count} nodes, at most {MAX_NODES} are supported"
                )
            }
            TreeError::TooManyTrees => write!(f, "more than {MAX_TREES} colours in one file"),
            TreeError::DuplicateName(n) => write!(f, "colour \"{n}\" appears twice"),
            TreeError::NameTooLong => write!(f, "colour name longer than {MAX_NAME} bytes"),
            TreeError::Empty => write!(f, "tree file holds no colours"),
            TreeError::MissingName { index } => write!(f, "tree {index} has no `name`"),
        }
    }
}

impl core::error::Error for TreeError {}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(channel: Channel, le: u8, left: u8, right: u8) -> Node {
        Node::Split {
            channel,
            le,
            left,
            right,
        }
    }

    #[test]
    fn classifies_by_walking_left_on_le() {
        let t = Tree::new(
            "blue",
            &[
                split(Channel::H, 97, 1, 2),
                Node::Leaf(false),
                split(Channel::V, 60, 3, 4),
                Node::Leaf(false),
                Node::Leaf(true),
            ],
        )
        .unwrap();
        assert_eq!(t.depth(), 2);
        assert!(!t.classify([97, 0, 255]));
        assert!(!t.classify([98, 0, 60]));
        assert!(t.classify([98, 0, 61]));
    }

    #[test]
    fn rejects_cycles_shared_children_and_orphans() {
        let cyc = Tree::new(
            "c",
            &[
                split(Channel::H, 1, 1, 2),
                Node::Leaf(true),
                split(Channel::S, 1, 0, 1),
            ],
        );
        assert!(matches!(
            cyc,
            Err(TreeError::Invalid {
                node: 2,
                problem: Problem::SharedChild {
                    field: "left",
                    index: 0
                },
                ..
            })
        ));
        let orphan = Tree::new("o", &[Node::Leaf(true), Node::Leaf(false)]);
        assert!(matches!(
            orphan,
            Err(TreeError::Invalid {
                node: 1,
                problem: Problem::Unreachable,
                ..
            })
        ));
        let oob = Tree::new("x", &[split(Channel::V, 3, 1, 7), Node::Leaf(true)]);
        assert!(matches!(
            oob,
            Err(TreeError::Invalid {
                problem: Problem::IndexOutOfRange {
                    field: "right",
                    index: 7,
                    len: 2
                },
                ..
            })
        ));
        assert!(matches!(
            Tree::new("e", &[]),
            Err(TreeError::Invalid {
                problem: Problem::NoNodes,
                ..
            })
        ));
    }
}
