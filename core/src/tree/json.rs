//! The JSON form of colour trees (`SPEC.md` section 3), read with `serde-json-core`.

use super::{Channel, MAX_NODES, MAX_TREES, Name, Node, Problem, Tree, TreeError, TreeSet};

/// Every field is optional so that a missing or misspelt one is reported by name during
/// validation ("split node lacks `left`") rather than as a bare serde error. (serde-json-core's
/// `custom-error-messages` feature would name it too, but panics on messages over 64 bytes.)
#[derive(serde::Deserialize)]
struct RawNode {
    channel: Option<Channel>,
    le: Option<u8>,
    left: Option<u8>,
    right: Option<u8>,
    line: Option<bool>,
}

/// Unknown fields (e.g. training metadata) are ignored.
#[derive(serde::Deserialize)]
struct RawTree {
    name: Option<Name>,
    nodes: Option<heapless::Vec<RawNode, MAX_NODES>>,
}

#[derive(serde::Deserialize)]
struct RawSet {
    colors: heapless::Vec<RawTree, MAX_TREES>,
}

impl RawNode {
    fn node(&self) -> Result<Node, Problem> {
        let any_split = self.channel.is_some()
            || self.le.is_some()
            || self.left.is_some()
            || self.right.is_some();
        match (self.line, any_split) {
            (Some(line), false) => Ok(Node::Leaf(line)),
            (None, true) => Ok(Node::Split {
                channel: self.channel.ok_or(Problem::MissingField("channel"))?,
                le: self.le.ok_or(Problem::MissingField("le"))?,
                left: self.left.ok_or(Problem::MissingField("left"))?,
                right: self.right.ok_or(Problem::MissingField("right"))?,
            }),
            _ => Err(Problem::NotSplitNorLeaf),
        }
    }
}

fn build(index: usize, raw: &RawTree) -> Result<Tree, TreeError> {
    let name = raw.name.as_ref().ok_or(TreeError::MissingName { index })?;
    let raw_nodes = raw.nodes.as_ref().ok_or_else(|| TreeError::Invalid {
        tree: name.clone(),
        node: 0,
        problem: Problem::NoNodes,
    })?;
    let mut nodes: heapless::Vec<Node, MAX_NODES> = heapless::Vec::new();
    for (i, r) in raw_nodes.iter().enumerate() {
        let node = r.node().map_err(|problem| TreeError::Invalid {
            tree: name.clone(),
            node: i as u8,
            problem,
        })?;
        // Same capacity as `raw.nodes`, so this cannot overflow.
        let _ = nodes.push(node);
    }
    Tree::new(name, &nodes)
}

pub(super) fn parse(json: &[u8]) -> Result<TreeSet, TreeError> {
    let raws: heapless::Vec<RawTree, MAX_TREES> = match serde_json_core::from_slice::<RawSet>(json)
    {
        Ok((set, _)) => set.colors,
        Err(set_err) => match serde_json_core::from_slice::<RawTree>(json) {
            Ok((one, _)) => {
                let mut v = heapless::Vec::new();
                let _ = v.push(one);
                v
            }
            // Report the error of the form the text was meant to have.
            Err(tree_err) => {
                let is_set = json.windows(8).any(|w| w == b"\"colors\"");
                return Err(TreeError::Json(if is_set { set_err } else { tree_err }));
            }
        },
    };
    if raws.is_empty() {
        return Err(TreeError::Empty);
    }
    let mut set = TreeSet::new();
    for (i, raw) in raws.iter().enumerate() {
        set.push(build(i, raw)?).map_err(|(_, e)| e)?;
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    const BLUE: &str = r#"{"name": "blue",
 "nodes": [
   {"channel": "h", "le": 97,  "left": 1, "right": 2},
   {"line": false},
   {"channel": "v", "le": 60,  "left": 3, "right": 4},
   {"line": false},
   {"line": true}
 ]}"#;

    #[test]
    fn parses_the_spec_example() {
        let set = TreeSet::from_json(BLUE.as_bytes()).unwrap();
        assert_eq!(set.len(), 1);
        let t = &set.trees()[0];
        assert_eq!(t.name(), "blue");
        assert_eq!(
            t.nodes()[2],
            Node::Split {
                channel: Channel::V,
                le: 60,
                left: 3,
                right: 4
            }
        );
    }

    #[test]
    fn parses_a_set_and_finds_by_name() {
        let json = std::format!(
            r#"{{"colors": [{BLUE}, {{"name": "red", "nodes": [{{"line": true}}]}}], "note": 1}}"#
        );
        let set = TreeSet::from_json(json.as_bytes()).unwrap();
        assert_eq!(set.get("red").map(|(i, _)| i), Some(1));
        assert!(set.get("green").is_none());
    }

    #[test]
    fn names_the_offending_field() {
        let bad = BLUE.replace(r#""le": 60,  "left": 3"#, r#""left": 3"#);
        let e = TreeSet::from_json(bad.as_bytes()).unwrap_err();
        assert_eq!(
            std::format!("{e}"),
            "tree \"blue\": node 2: split node lacks `le`"
        );
        let typo = BLUE.replace(r#""left": 3"#, r#""lfet": 3"#);
        let e = std::format!("{}", TreeSet::from_json(typo.as_bytes()).unwrap_err());
        assert_eq!(e, "tree \"blue\": node 2: split node lacks `left`");
        let long_typo = BLUE.replace(
            r#""left": 3"#,
            r#""a_very_long_misspelt_field_name_that_goes_on_and_on": 3"#,
        );
        assert!(TreeSet::from_json(long_typo.as_bytes()).is_err());
        assert_eq!(
            TreeSet::from_json(br#"{"nodes": [{"line": true}]}"#).unwrap_err(),
            TreeError::MissingName { index: 0 }
        );
        let range = BLUE.replace("97", "300");
        assert!(matches!(
            TreeSet::from_json(range.as_bytes()),
            Err(TreeError::Json(_))
        ));
        let dup = std::format!(r#"{{"colors": [{BLUE}, {BLUE}]}}"#);
        assert_eq!(
            TreeSet::from_json(dup.as_bytes()).unwrap_err(),
            TreeError::DuplicateName(Name::try_from("blue").unwrap())
        );
        assert_eq!(
            TreeSet::from_json(br#"{"colors": []}"#).unwrap_err(),
            TreeError::Empty
        );
        assert!(TreeSet::from_json(b"").is_err());
        assert!(TreeSet::from_json(&BLUE.as_bytes()[..40]).is_err());
    }
}
