//! The JSON form of colour trees (`docs/preprocessing.md`), read with `serde-json-core`.

use core::fmt;

use super::{Channel, MAX_NODES, Name, Node, Problem, Tree, TreeError, TreeSet};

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

type RawNodes = heapless::Vec<RawNode, MAX_NODES>;

/// Top-level and per-tree keys; anything else (e.g. training metadata) is skipped.
#[derive(serde::Deserialize)]
#[serde(field_identifier, rename_all = "lowercase")]
enum Key {
    Name,
    Nodes,
    Colors,
    #[serde(other)]
    Other,
}

/// Parsing state shared by the visitors. Each tree is validated and pushed into `set` as soon as
/// it has been read, so no large value travels up through serde's return values: the parse needs
/// about one tree's raw nodes (0.5 KiB) of stack, not a whole set's.
struct State<'a> {
    set: &'a mut TreeSet,
    /// A validation error, raised as a serde error to stop the parser and reported instead.
    error: &'a mut Option<TreeError>,
}

impl State<'_> {
    fn add<E: serde::de::Error>(
        &mut self,
        name: Option<Name>,
        nodes: Option<RawNodes>,
    ) -> Result<(), E> {
        let index = self.set.len();
        let result = match name {
            None => Err(TreeError::MissingName { index }),
            Some(name) => {
                build(&name, nodes.as_ref()).and_then(|t| self.set.push(t).map_err(|(_, e)| e))
            }
        };
        result.map_err(|e| {
            *self.error = Some(e);
            E::custom("invalid tree")
        })
    }
}

fn build(name: &Name, raw: Option<&RawNodes>) -> Result<Tree, TreeError> {
    let invalid = |node: usize, problem| TreeError::Invalid {
        tree: name.clone(),
        node: node as u8,
        problem,
    };
    let raw = raw.ok_or_else(|| invalid(0, Problem::NoNodes))?;
    let mut nodes: heapless::Vec<Node, MAX_NODES> = heapless::Vec::new();
    for (i, r) in raw.iter().enumerate() {
        // Same capacity as `raw`, so this cannot overflow.
        let _ = nodes.push(r.node().map_err(|p| invalid(i, p))?);
    }
    Tree::new(name, &nodes)
}

/// The top level: either one tree (`name`, `nodes`) or a set (`colors`).
struct Top<'a>(State<'a>);
/// The `colors` array.
struct Colors<'s, 'a>(&'s mut State<'a>);
/// One tree inside `colors`.
struct OneTree<'s, 'a>(&'s mut State<'a>);

impl<'de> serde::de::DeserializeSeed<'de> for Top<'_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> serde::de::Visitor<'de> for Top<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a tree object or {\"colors\": [...]}")
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(mut self, mut map: A) -> Result<(), A::Error> {
        let (mut name, mut nodes, mut colors) = (None, None, false);
        while let Some(key) = map.next_key::<Key>()? {
            match key {
                Key::Name => name = Some(map.next_value::<Name>()?),
                Key::Nodes => nodes = Some(map.next_value::<RawNodes>()?),
                Key::Colors => {
                    map.next_value_seed(Colors(&mut self.0))?;
                    colors = true;
                }
                Key::Other => {
                    map.next_value::<serde::de::IgnoredAny>()?;
                }
            }
        }
        if colors {
            Ok(())
        } else {
            self.0.add(name, nodes)
        }
    }
}

impl<'de> serde::de::DeserializeSeed<'de> for Colors<'_, '_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> serde::de::Visitor<'de> for Colors<'_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of trees")
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(OneTree(&mut *self.0))?.is_some() {}
        Ok(())
    }
}

impl<'de> serde::de::DeserializeSeed<'de> for OneTree<'_, '_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> serde::de::Visitor<'de> for OneTree<'_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a tree object")
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let (mut name, mut nodes) = (None, None);
        while let Some(key) = map.next_key::<Key>()? {
            match key {
                Key::Name => name = Some(map.next_value::<Name>()?),
                Key::Nodes => nodes = Some(map.next_value::<RawNodes>()?),
                Key::Colors | Key::Other => {
                    map.next_value::<serde::de::IgnoredAny>()?;
                }
            }
        }
        self.0.add(name, nodes)
    }
}

pub(super) fn parse(json: &[u8]) -> Result<TreeSet, TreeError> {
    let mut set = TreeSet::new();
    let mut error = None;
    let state = State {
        set: &mut set,
        error: &mut error,
    };
    let mut de = serde_json_core::de::Deserializer::new(json, None);
    let parsed =
        serde::de::DeserializeSeed::deserialize(Top(state), &mut de).and_then(|()| de.end());
    match (parsed, error) {
        (_, Some(e)) => Err(e),
        (Err(e), None) => Err(TreeError::Json(e)),
        (Ok(_), None) if set.is_empty() => Err(TreeError::Empty),
        (Ok(_), None) => Ok(set),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Arbitrary bytes, and valid JSON with bytes overwritten: an error or a set, no panic.
        #[test]
        fn never_panics(bytes in prop::collection::vec(any::<u8>(), 0..300),
                        edits in prop::collection::vec((0usize..200, any::<u8>()), 0..4)) {
            let _ = TreeSet::from_json(&bytes);
            let mut json = BLUE.as_bytes().to_vec();
            for (at, b) in edits {
                let n = json.len();
                json[at % n] = b;
            }
            if let Ok(set) = TreeSet::from_json(&json) {
                prop_assert!(!set.is_empty());
            }
        }
    }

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
        let nine: std::vec::Vec<std::string::String> = (0..9)
            .map(|i| std::format!(r#"{{"name": "c{i}", "nodes": [{{"line": true}}]}}"#))
            .collect();
        let nine = std::format!(r#"{{"colors": [{}]}}"#, nine.join(","));
        assert_eq!(
            TreeSet::from_json(nine.as_bytes()).unwrap_err(),
            TreeError::TooManyTrees
        );
        let leaves = std::vec![r#"{"line": true}"#; MAX_NODES + 1].join(",");
        let big = std::format!(r#"{{"name": "big", "nodes": [{leaves}]}}"#);
        assert!(matches!(
            TreeSet::from_json(big.as_bytes()),
            Err(TreeError::Json(_))
        ));
        assert!(TreeSet::from_json(b"").is_err());
        assert!(TreeSet::from_json(&BLUE.as_bytes()[..40]).is_err());
    }
}
