//! Crash-safe file writes: data goes to a temporary file beside the target, is flushed to disk,
//! and is then renamed over the target, so a crash never leaves a half-written file under the
//! real name.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// The directory holding `path` (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Writes `bytes` to `path` atomically, once [`crate::paths::output`] allows it.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::paths::output(path)?;
    let path = &crate::paths::write_target(path)?;
    let dir = parent_dir(path);
    let name = path
        .file_name()
        .with_context(|| format!("{}: not a file path", path.display()))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("tg-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("out.csv");
        super::write(&p, b"old").unwrap();
        super::write(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        assert!(super::write(&dir.join("missing/x"), b"x").is_err());
        // Through a symbolic link: the file it points to is written, the link stays.
        #[cfg(unix)]
        {
            let link = dir.join("link.csv");
            std::os::unix::fs::symlink(&p, &link).unwrap();
            super::write(&link, b"through").unwrap();
            assert_eq!(std::fs::read(&p).unwrap(), b"through");
            assert!(
                std::fs::symlink_metadata(&link)
                    .unwrap()
                    .file_type()
                    .is_symlink()
            );
            let dangling = dir.join("dangling.csv");
            std::os::unix::fs::symlink(dir.join("nothing"), &dangling).unwrap();
            let e = super::write(&dangling, b"x").unwrap_err().to_string();
            assert!(e.contains("a symbolic link to nothing"), "{e}");
            std::fs::remove_file(&link).unwrap();
            std::fs::remove_file(&dangling).unwrap();
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
