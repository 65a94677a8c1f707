//! Files are written whole or not at all: into a temporary file beside the
//! target, then renamed over it, so an error never leaves half a file.
//!
//! A command that writes several outputs prepares them all *before* its work
//! ([`PendingFile::create`], and for data sets
//! `data::dataset::PendingDataset::create`): a path that cannot
//! be written fails at once, with the reason, instead of after minutes of
//! work. The outputs are filled as the work goes and appear under their
//! names together, at the end ([`PendingFile::persist`]); an error on the
//! way leaves nothing behind (the temporaries are removed when dropped).

use anyhow::{bail, Context, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The directory `path` goes in, created if missing, and the directories
/// this created: dropped unkept, they are removed again if still empty, so
/// an output that never appears leaves no directory behind either. If an
/// ancestor is a regular file, the error says which one, for which output.
pub fn output_dir(path: &Path) -> Result<(PathBuf, CreatedDirs)> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    check_output_dir(&dir)?;
    // Deepest first, so they can be removed in this order.
    let missing: Vec<PathBuf> = dir
        .ancestors()
        .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
        .map(Path::to_path_buf)
        .collect();
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot write {}: cannot create {}", path.display(), dir.display()))?;
    Ok((dir, CreatedDirs(missing)))
}

/// Directories [`output_dir`] created for an output not yet written:
/// removed on drop (each only if empty) unless [`keep`](Self::keep) is called.
#[derive(Debug, Default)]
pub struct CreatedDirs(Vec<PathBuf>);

impl CreatedDirs {
    /// The output was written: the directories stay.
    pub fn keep(mut self) {
        self.0.clear();
    }
}

impl Drop for CreatedDirs {
    fn drop(&mut self) {
        for dir in &self.0 {
            // Fails, and keeps the directory, if anything is in it.
            let _ = std::fs::remove_dir(dir);
        }
    }
}

/// Checks, without creating anything, that `dir` can be an output
/// directory: it is not a file and no ancestor of it is.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    if let Some(file) = dir.ancestors().find(|a| a.is_file()) {
        bail!(
            "cannot write into {}: {} is a file, not a directory",
            dir.display(),
            file.display()
        );
    }
    Ok(())
}

/// An output file, prepared before the work: its directory exists and takes
/// a new file, and the target is not a directory. It appears under its name
/// only at [`persist`](Self::persist).
pub struct PendingFile {
    path: PathBuf,
    tmp: tempfile::NamedTempFile,
    // After `tmp`: fields drop in order, so the temporary is gone before its directory is removed.
    created: CreatedDirs,
}

impl PendingFile {
    /// Checks that `path` can be written and opens its temporary file.
    pub fn create(path: &Path) -> Result<Self> {
        if path.is_dir() {
            bail!("cannot write {}: it is a directory", path.display());
        }
        let (dir, created) = output_dir(path)?;
        let tmp = tempfile::Builder::new()
            .prefix(".eomap-")
            .tempfile_in(&dir)
            .with_context(|| format!("cannot write {}: {} takes no new file", path.display(), dir.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            created,
        })
    }

    /// [`create`](Self::create) for an optional output.
    pub fn create_optional(path: Option<&Path>) -> Result<Option<Self>> {
        path.map(Self::create).transpose()
    }

    /// The target's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Fills the temporary file through `fill` (buffered).
    pub fn fill(&mut self, fill: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> Result<()>) -> Result<()> {
        let path = self.path.clone();
        let mut w = BufWriter::new(self.tmp.as_file_mut());
        fill(&mut w).with_context(|| format!("while writing {}", path.display()))?;
        w.flush().with_context(|| format!("while writing {}", path.display()))?;
        Ok(())
    }

    /// Sets the contents to `bytes`.
    pub fn set(&mut self, bytes: &[u8]) -> Result<()> {
        self.fill(|w| Ok(w.write_all(bytes)?))
    }

    /// Renames the finished file over its target.
    pub fn persist(self) -> Result<()> {
        // A temporary file is private (0600); the result is an ordinary file.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            self.tmp
                .as_file()
                .set_permissions(std::fs::Permissions::from_mode(0o644))
                .with_context(|| format!("cannot set the mode of {}", self.path.display()))?;
        }
        self.persist_private()
    }

    /// Renames the finished file over its target, readable by its owner
    /// only (the temporary file's mode, 0600): for secret keys.
    pub fn persist_private(self) -> Result<()> {
        let Self { path, tmp, created } = self;
        tmp.persist(&path)
            .with_context(|| format!("cannot rename into {}", path.display()))?;
        created.keep();
        Ok(())
    }
}

/// Writes `path` through `fill`, atomically.
pub fn write_atomic(path: &Path, fill: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> Result<()>) -> Result<()> {
    let mut file = PendingFile::create(path)?;
    file.fill(fill)?;
    file.persist()
}

/// Writes bytes to `path`, atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| Ok(w.write_all(bytes)?))
}

/// The bytes of a file of at most `limit` bytes, refused before it is read
/// whole if it is larger. `what` names the kind of file in errors.
pub fn read_bounded(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>> {
    let len = std::fs::metadata(path)
        .with_context(|| format!("cannot read {what} {}", path.display()))?
        .len();
    if len > limit {
        bail!(
            "{}: {len} bytes, larger than any {what} ({limit} bytes at most)",
            path.display()
        );
    }
    std::fs::read(path).with_context(|| format!("cannot read {what} {}", path.display()))
}

/// Persists every prepared output, in order: the last step of a command.
pub fn persist_all(files: impl IntoIterator<Item = Option<PendingFile>>) -> Result<()> {
    files.into_iter().flatten().try_for_each(PendingFile::persist)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_under_a_file_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("afile");
        std::fs::write(&file, b"x").unwrap();
        let err = PendingFile::create(&file.join("sub/out.json"))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("afile is a file, not a directory"), "{err}");
        let err = PendingFile::create(dir.path()).err().unwrap().to_string();
        assert!(err.contains("is a directory"), "{err}");
    }

    #[test]
    fn nothing_appears_before_persist_and_nothing_is_left_on_error() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.bin");
        let mut f = PendingFile::create(&target).unwrap();
        f.set(b"hello").unwrap();
        assert!(!target.exists());
        f.persist().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"hello");
        // Dropped without persist: the old file stays, no temporary is left.
        let mut f = PendingFile::create(&target).unwrap();
        f.set(b"other").unwrap();
        drop(f);
        assert_eq!(std::fs::read(&target).unwrap(), b"hello");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // Nor the directories it created for itself; persisted, they stay.
        let deep = dir.path().join("a/b/out.json");
        drop(PendingFile::create(&deep).unwrap());
        assert!(!dir.path().join("a").exists());
        let mut f = PendingFile::create(&deep).unwrap();
        f.set(b"{}").unwrap();
        f.persist().unwrap();
        assert_eq!(std::fs::read(&deep).unwrap(), b"{}");
    }
}
