//! What a command reads, and where it may write: an output never replaces an input.
//!
//! Every input file or directory is read through [`read`], [`read_to_string`] or announced
//! with [`input`], which remembers it (its device and inode, and its canonical path). Every
//! output is checked by [`output`] (files) or [`output_dir`] (directories) before it is
//! written, and again by [`crate::atomic::write`] as it is written:
//!
//! - an output that is one of the command's inputs, or lies inside an input directory (a
//!   camera's frames, a survey), is refused;
//! - an output that exists but is not a regular file (a directory, `/dev/null`, a device, a
//!   fifo) is refused, since the rename that writes it would replace it;
//! - two outputs of one command that name the same place are refused ([`distinct_outputs`]);
//! - an output whose directory does not exist is refused; an output directory is created only
//!   when its parent exists.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result, bail};

/// One input: what identifies it on disk.
struct Input {
    id: Option<(u64, u64)>,
    canonical: Option<PathBuf>,
    shown: PathBuf,
    dir: bool,
}

static INPUTS: Mutex<Option<Vec<Input>>> = Mutex::new(None);

/// Starts remembering inputs (see the module docs).
pub fn track_inputs() {
    let mut inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    inputs.get_or_insert_with(Vec::new);
}

#[cfg(unix)]
fn id(meta: &std::fs::Metadata) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    Some((meta.dev(), meta.ino()))
}

#[cfg(not(unix))]
fn id(_: &std::fs::Metadata) -> Option<(u64, u64)> {
    None
}

/// Remembers `path` as an input of this command (a file or a directory of inputs).
pub fn input(path: &Path) {
    let mut inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    let Some(inputs) = inputs.as_mut() else {
        return;
    };
    let meta = std::fs::metadata(path).ok();
    let entry = Input {
        id: meta.as_ref().and_then(id),
        canonical: std::fs::canonicalize(path).ok(),
        shown: path.to_owned(),
        dir: meta.as_ref().is_some_and(|m| m.is_dir()),
    };
    inputs.push(entry);
}

/// Most bytes read from an input that is not a regular file (a pipe, `<(...)`, a device),
/// whose size is not known before it is read: `/dev/zero` must end in an error, not take
/// all memory.
pub const MAX_STREAM_INPUT: u64 = 1 << 30;

/// Reads an input file whole; the error names it.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read as _;
    input(path);
    let meta = std::fs::metadata(path).ok();
    if meta.as_ref().is_some_and(|m| m.is_dir()) {
        bail!("{}: is a directory, not a file", path.display());
    }
    let cannot = || format!("cannot read {}", path.display());
    if meta.is_some_and(|m| m.is_file()) {
        return std::fs::read(path).with_context(cannot);
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_STREAM_INPUT + 1).read_to_end(&mut bytes))
        .with_context(cannot)?;
    if bytes.len() as u64 > MAX_STREAM_INPUT {
        bail!(
            "{}: not a regular file, and more than {} MiB came from it; give a file",
            path.display(),
            MAX_STREAM_INPUT >> 20
        );
    }
    Ok(bytes)
}

/// Reads an input text file whole, without the byte-order mark some editors put first
/// (a spreadsheet's CSV export); the error names it.
pub fn read_to_string(path: &Path) -> Result<String> {
    let bytes = read(path)?;
    let mut text = String::from_utf8(bytes)
        .map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", path.display()))?;
    if text.starts_with('\u{feff}') {
        text.drain(..'\u{feff}'.len_utf8());
    }
    Ok(text)
}

/// The input that `path` is, if any.
fn input_at(path: &Path) -> Option<PathBuf> {
    let meta = std::fs::metadata(path).ok();
    let (at, canonical) = (meta.as_ref().and_then(id), std::fs::canonicalize(path).ok());
    let inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    inputs
        .as_ref()?
        .iter()
        .find(|i| (at.is_some() && i.id == at) || (canonical.is_some() && i.canonical == canonical))
        .map(|i| i.shown.clone())
}

/// The input directory that holds `path`, if any.
fn input_dir_holding(path: &Path) -> Option<PathBuf> {
    let at = destination(path);
    let inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    inputs
        .as_ref()?
        .iter()
        .find(|i| i.dir && i.canonical.as_ref().is_some_and(|c| at.starts_with(c)))
        .map(|i| i.shown.clone())
}

/// Checks that the file `path` may be written (see the module docs).
pub fn output(path: &Path) -> Result<()> {
    let dir = crate::atomic::parent_dir(path);
    if !dir.is_dir() {
        bail!(
            "cannot write {}: directory {} does not exist",
            path.display(),
            dir.display()
        );
    }
    if let Some(input) = input_at(path) {
        bail!(
            "{}: is also an input ({}); write the output under another name",
            path.display(),
            input.display()
        );
    }
    if let Some(dir) = input_dir_holding(path) {
        bail!(
            "{}: is inside {}, a directory this command reads; write the output elsewhere",
            path.display(),
            dir.display()
        );
    }
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => match std::fs::metadata(path) {
            Ok(t) if !t.is_file() => bail!("{}: not a regular file", path.display()),
            Ok(_) => Ok(()),
            Err(_) => bail!(
                "{}: a symbolic link to nothing; write to a file path",
                path.display()
            ),
        },
        Ok(m) if !m.is_file() => bail!(
            "{}: exists and is not a regular file; write to a file path",
            path.display()
        ),
        _ => Ok(()),
    }
}

/// The file a write to `path`, which passed [`output`] (so a link there points to a file),
/// lands in: `path` itself, or the file a symbolic link there points to, which must then
/// pass [`output`] too. The rename that writes an output would otherwise replace the link
/// with a file and leave its target as it was.
pub fn write_target(path: &Path) -> Result<PathBuf> {
    let is_link = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink());
    if !is_link {
        return Ok(path.to_owned());
    }
    let target = std::fs::canonicalize(path)
        .with_context(|| format!("cannot resolve the link {}", path.display()))?;
    output(&target)?;
    Ok(target)
}

/// Where `path` would be written: its directory made canonical, and its name (the file need
/// not exist yet).
fn destination(path: &Path) -> PathBuf {
    let dir = crate::atomic::parent_dir(path);
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_owned());
    match path.file_name() {
        Some(name) => dir.join(name),
        None => std::fs::canonicalize(path).unwrap_or_else(|_| path.to_owned()),
    }
}

/// Refuses two outputs of one command (`(option, path)`: files or directories) that name
/// the same place, by any spelling: the second written would replace the first, or a
/// directory made for one would stop the other being written at the end of a long run.
pub fn distinct_outputs(outputs: &[(&str, &Path)]) -> Result<()> {
    for (i, (a, pa)) in outputs.iter().enumerate() {
        for (b, pb) in &outputs[..i] {
            if destination(pa) == destination(pb) {
                bail!(
                    "{} is given to both {b} and {a}; give each output its own name",
                    pa.display()
                );
            }
        }
    }
    Ok(())
}

/// Refuses the output file `path` inside `dir`, the output directory of `option`, whose
/// pictures it could be named like.
pub fn outside_dir(path: &Path, dir: &Path, option: &str) -> Result<()> {
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| destination(dir));
    if destination(path).starts_with(&dir) {
        bail!(
            "{}: is inside the {option} directory; write it elsewhere",
            path.display()
        );
    }
    Ok(())
}

/// Checks that the directory `path` may receive outputs: an existing directory that is no
/// input, or a new one whose parent exists. Creates nothing.
pub fn output_dir(path: &Path) -> Result<()> {
    if let Some(input) = input_at(path) {
        bail!(
            "{}: is also an input ({}); write the outputs to another directory",
            path.display(),
            input.display()
        );
    }
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => bail!("{}: exists and is not a directory", path.display()),
        Err(_) => {
            let parent = crate::atomic::parent_dir(path);
            if parent.is_dir() {
                Ok(())
            } else {
                bail!(
                    "cannot create {}: directory {} does not exist",
                    path.display(),
                    parent.display()
                )
            }
        }
    }
}

/// [`output_dir`], then creates the directory if needed (not its parents).
pub fn create_output_dir(path: &Path) -> Result<()> {
    output_dir(path)?;
    match std::fs::create_dir(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && path.is_dir() => Ok(()),
        Err(e) => Err(e).with_context(|| format!("cannot create {}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_outputs_may_not_name_one_place() {
        let dir = std::env::temp_dir().join(format!("tg-distinct-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("r.json"), dir.join("r.gif"));
        assert!(distinct_outputs(&[("--report", &a), ("--animation", &b)]).is_ok());
        let again = dir.join(".").join("r.json");
        let e = distinct_outputs(&[("--report", &a), ("--plot", &b), ("--animation", &again)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("given to both --report and --animation"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn outputs_never_replace_inputs_or_non_files() {
        track_inputs();
        let dir = std::env::temp_dir().join(format!("tg-paths-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.csv");
        std::fs::write(&a, "x").unwrap();
        assert!(output(&a).is_ok(), "not an input yet");
        read(&a).unwrap();
        let e = output(&a).unwrap_err().to_string();
        assert!(e.contains("is also an input"), "{e}");
        // The same file by another spelling.
        let other = dir.join(".").join("a.csv");
        assert!(output(&other).is_err());
        assert!(
            output(&dir)
                .unwrap_err()
                .to_string()
                .contains("not a regular file")
        );
        assert!(output(Path::new("/dev/null")).is_err());
        assert!(output(&dir.join("missing/b.csv")).is_err());
        assert!(output(&dir.join("b.csv")).is_ok());
        assert!(output_dir(&dir.join("new")).is_ok());
        assert!(output_dir(&dir.join("missing/new")).is_err());
        assert!(output_dir(&a).is_err());
        // A byte-order mark is not part of the text.
        let bom = dir.join("bom.csv");
        std::fs::write(&bom, "\u{feff}p0,p1\n").unwrap();
        assert_eq!(read_to_string(&bom).unwrap(), "p0,p1\n");
        // Nothing is written into a directory of inputs.
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).unwrap();
        input(&frames);
        let e = output(&frames.join("log.jsonl")).unwrap_err().to_string();
        assert!(e.contains("a directory this command reads"), "{e}");
        assert!(output(&dir.join("log.jsonl")).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
