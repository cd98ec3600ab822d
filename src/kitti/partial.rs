//! Output files that are either complete or absent: written under a
//! temporary name beside their destination and renamed into place when
//! finished. The results writer, `track`'s selection dump and the CLI's
//! JSON summaries all write through it.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::{io_err, KittiError};

/// An output written under `<name>.partial` beside its destination and
/// renamed into place only when complete: a failed run leaves no truncated
/// file (the temporary one is removed when dropped unfinished).
pub struct PartialFile {
    path: PathBuf,
    partial: PathBuf,
    writer: std::io::BufWriter<std::fs::File>,
    done: bool,
}

impl PartialFile {
    /// Creates the file's directory too.
    pub fn create(path: &Path) -> Result<Self, KittiError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| io_err(dir, "cannot create directory", e))?;
        }
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".partial");
        let partial = path.with_file_name(name);
        let file =
            std::fs::File::create(&partial).map_err(|e| io_err(&partial, "cannot create", e))?;
        Ok(PartialFile {
            path: path.to_path_buf(),
            partial,
            writer: std::io::BufWriter::new(file),
            done: false,
        })
    }

    /// Appends `bytes`; an error names the destination.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), KittiError> {
        self.writer
            .write_all(bytes)
            .map_err(|e| io_err(&self.path, "cannot write", e))
    }

    /// Flushes and syncs the file, then renames it into place.
    pub fn finish(mut self) -> Result<(), KittiError> {
        self.writer
            .flush()
            .and_then(|()| self.writer.get_ref().sync_all())
            .map_err(|e| io_err(&self.path, "cannot write", e))?;
        std::fs::rename(&self.partial, &self.path)
            .map_err(|e| io_err(&self.path, "cannot rename into place", e))?;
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
