//! robot.json is strict at every level: an unknown field is an error that suggests the nearest
//! known one, and a value of the wrong type names its field.
//!
//! The core's parser (serde-json-core, no_std) skips unknown fields and reports a wrong type
//! as "Invalid number" without a name, so this pass runs over the JSON first. The known fields
//! are read from the structs' own `Deserialize` impls, so the list cannot drift from them.

use anyhow::{Result, bail};
use serde::de::{self, Deserialize, Visitor};
use serde_json::Value;
use trajguide_core::control::RobotConfig;
use trajguide_core::control::sight::LineRule;

/// The field names a `Deserialize` struct asks for.
fn fields_of<'de, T: Deserialize<'de>>() -> &'static [&'static str] {
    let mut found = &[][..];
    let _ = T::deserialize(FieldNames(&mut found));
    found
}

/// A deserializer that only records the fields of the struct asked for.
struct FieldNames<'a>(&'a mut &'static [&'static str]);

#[derive(Debug)]
struct Stop;

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("field names recorded")
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: std::fmt::Display>(_: T) -> Self {
        Stop
    }
}

impl<'de> de::Deserializer<'de> for FieldNames<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
        Err(Stop)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = fields;
        Err(Stop)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
        ignored_any
    }
}

/// Checks the robot.json object `top` (without its `motor` section, which its own
/// deserializer checks): known fields only, each of the right type, and each value one the
/// core's parser takes on its own (so "Invalid number" for a `u8` of 300 gets its field's name).
pub fn check(top: &serde_json::Map<String, Value>) -> Result<()> {
    check_object(top, fields_of::<RobotConfig>(), "")?;
    for (key, value) in top.iter().filter(|(k, _)| *k != "line") {
        parses_alone(&serde_json::json!({ key: value }), key, value)?;
    }
    if let Some(line) = top.get("line") {
        let Some(line) = line.as_object() else {
            bail!("`line`: expected an object, got {}", kind(line));
        };
        check_object(line, fields_of::<LineRule>(), "line.")?;
        for (key, value) in line {
            let name = format!("line.{key}");
            parses_alone(&serde_json::json!({ "line": { key: value } }), &name, value)?;
        }
    }
    Ok(())
}

/// Whether the core's parser takes `object`, a robot.json holding only field `name`. (Every
/// range the core checks is of one field, so a field fine alone is fine with the others.)
fn parses_alone(object: &Value, name: &str, value: &Value) -> Result<()> {
    match RobotConfig::from_json(object.to_string().as_bytes()) {
        Ok(_) => Ok(()),
        Err(e) => bail!("`{name}`: {value} is not accepted: {e}"),
    }
}

fn check_object(
    object: &serde_json::Map<String, Value>,
    known: &[&str],
    prefix: &str,
) -> Result<()> {
    for (key, value) in object {
        if !known.contains(&key.as_str()) {
            match nearest(key, known) {
                Some(n) => bail!("unknown field `{prefix}{key}`; did you mean `{prefix}{n}`?"),
                None => bail!(
                    "unknown field `{prefix}{key}`; the fields are: {}",
                    known.join(", ")
                ),
            }
        }
        if prefix.is_empty() && key == "line" {
            continue;
        }
        if !value.is_number() {
            bail!("`{prefix}{key}`: expected a number, got {}", kind(value));
        }
    }
    Ok(())
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// The known name closest to `key`, if it is close (at most a third of its letters differ).
fn nearest<'a>(key: &str, known: &[&'a str]) -> Option<&'a str> {
    known
        .iter()
        .map(|k| (distance(key, k), *k))
        .min()
        .filter(|&(d, _)| d <= key.len().max(3) / 3)
        .map(|(_, k)| k)
}

/// Levenshtein distance.
fn distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_field_lists_come_from_the_structs() {
        let robot = fields_of::<RobotConfig>();
        assert!(
            robot.contains(&"v_max") && robot.contains(&"line"),
            "{robot:?}"
        );
        assert!(fields_of::<LineRule>().contains(&"max_fill"));
    }

    #[test]
    fn unknown_fields_and_wrong_types_are_named() {
        let check_text = |t: &str| {
            let v: Value = serde_json::from_str(t).unwrap();
            check(v.as_object().unwrap()).map_err(|e| e.to_string())
        };
        assert_eq!(
            check_text(r#"{"v_max": 0.5, "line": {"max_fill": 0.4}}"#),
            Ok(())
        );
        for (json, want) in [
            (
                r#"{"vmax": 0.8}"#,
                "unknown field `vmax`; did you mean `v_max`?",
            ),
            (
                r#"{"v_max": "1"}"#,
                "`v_max`: expected a number, got a string",
            ),
            (
                r#"{"line": {"max_fil": 1}}"#,
                "did you mean `line.max_fill`?",
            ),
            (r#"{"line": 3}"#, "`line`: expected an object"),
            (
                r#"{"line": {"follow_cells": 300}}"#,
                "`line.follow_cells`: 300 is not accepted",
            ),
            (
                r#"{"hold_s": 1, "v_max": -1}"#,
                "`v_max`: -1 is not accepted",
            ),
            (r#"{"zzzzzzzz": 1}"#, "the fields are: "),
        ] {
            let e = check_text(json).unwrap_err();
            assert!(e.contains(want), "{json}: {e}");
        }
    }
}
