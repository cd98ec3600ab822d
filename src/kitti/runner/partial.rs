//! Outputs that are either complete or absent: written beside their
//! destination and renamed into place when finished.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::RunError;

/// An output written under a temporary name beside its destination and
/// renamed into place only when complete: a failed run leaves no truncated
/// file (the temporary one is removed when dropped unfinished).
pub(super) struct PartialFile {
    path: PathBuf,
    partial: PathBuf,
    pub(super) writer: std::io::BufWriter<std::fs::File>,
    done: bool,
}

impl PartialFile {
    /// Creates the file's directory too, as the results writer does.
    pub(super) fn create(path: &Path) -> Result<Self, RunError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| RunError::Io {
                path: dir.to_path_buf(),
                action: "cannot create directory",
                source,
            })?;
        }
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".partial");
        let partial = path.with_file_name(name);
        let file = std::fs::File::create(&partial).map_err(|source| RunError::Io {
            path: partial.clone(),
            action: "cannot create",
            source,
        })?;
        Ok(PartialFile {
            path: path.to_path_buf(),
            partial,
            writer: std::io::BufWriter::new(file),
            done: false,
        })
    }

    pub(super) fn error(&self, action: &'static str, source: std::io::Error) -> RunError {
        RunError::Io {
            path: self.path.clone(),
            action,
            source,
        }
    }

    pub(super) fn finish(mut self) -> Result<(), RunError> {
        self.writer
            .flush()
            .map_err(|e| self.error("cannot write", e))?;
        std::fs::rename(&self.partial, &self.path)
            .map_err(|e| self.error("cannot rename into place", e))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for PartialFile {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}
