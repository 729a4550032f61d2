//! Result files: written atomically — a temporary file, flushed to disk, renamed into
//! place, and the directory flushed too — so neither a kill nor a power loss leaves a
//! half-written file behind.

use std::path::Path;

use crate::error::{Error, Result, format_err};

fn io_err(path: &Path, source: std::io::Error) -> Error {
    Error::Io { path: path.display().to_string(), err: source }
}

/// Writes `bytes` to `path` via a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via_temp(path, |tmp| std::fs::write(tmp, bytes).map_err(|e| io_err(tmp, e)))
}

/// Writes `path` through `write`, which is handed a temporary path in the same directory;
/// the file is renamed into place only once `write` succeeded, so a crash never leaves a
/// half-written file (checkpoints are written this way).
pub fn write_via_temp(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    // `name.tmp.ext`: the temporary file keeps its extension, which some writers (the
    // figures' PNG encoder) read the format from.
    let tmp = match path.extension().and_then(|e| e.to_str()) {
        Some(ext) => path.with_extension(format!("tmp.{ext}")),
        None => path.with_extension("tmp"),
    };
    write(&tmp)?;
    // Some writers (safetensors) create their files owner-only; results are for everyone.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o644)).map_err(|e| io_err(&tmp, e))?;
    }
    // The data must be on disk before the rename makes it visible, and the rename itself
    // is durable only once the directory is flushed.
    std::fs::File::open(&tmp).and_then(|f| f.sync_all()).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| io_err(path, e))?;
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::File::open(dir).and_then(|f| f.sync_all()).map_err(|e| io_err(dir, e))
}

/// A short, platform-independent hash of `text` (the top 32 bits of FNV-1a, as 8 hex
/// digits): what names a config in `runs.csv`.
pub fn short_hash(text: &str) -> String {
    let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    format!("{:08x}", h >> 32)
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("our result types serialise");
    write_atomic(path, format!("{text}\n").as_bytes())
}

/// Reads a JSON file into `T`, naming the file in any error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| format_err(path, e))
}

/// Writes rows as CSV with a header, atomically.
pub fn write_csv<T: serde::Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let mut w = csv::Writer::from_writer(vec![]);
    for row in rows {
        w.serialize(row).map_err(|e| format_err(path, e))?;
    }
    let bytes = w.into_inner().map_err(|e| format_err(path, e))?;
    write_atomic(path, &bytes)
}

/// Creates `dir` (and parents).
pub fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))
}

/// An exclusive lock on an output directory, held until dropped (or the process ends): a
/// second sweep or reproduction on the same directory is refused instead of redoing, or
/// deleting, the first one's runs in progress.
///
/// The file itself stays after the holder exits, emptied of its PID: deleting a file that
/// others may have opened would let two processes each lock a different `.lock` (a
/// well-known race of `flock` on unlinked files). An empty or stale `.lock` locks nothing.
#[derive(Debug)]
pub struct DirLock {
    file: std::fs::File,
    exclusive: bool,
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Still holding the lock here, so no other holder's PID can be erased.
        if self.exclusive {
            let _ = self.file.set_len(0);
        }
    }
}

/// Takes the lock of `dir` (the file `dir/.lock`, holding the owner's PID), creating `dir`
/// first. Refused with [`Error::Locked`] naming the holder's PID while another process
/// holds it.
pub fn lock_dir(dir: &Path) -> Result<DirLock> {
    use std::io::{Seek, Write};
    let (mut file, path) = flock_dir(dir, libc::LOCK_EX)?;
    file.set_len(0).and_then(|_| file.rewind()).map_err(|e| io_err(&path, e))?;
    write!(file, "{}", std::process::id()).map_err(|e| io_err(&path, e))?;
    Ok(DirLock { file, exclusive: true })
}

/// Takes `dir`'s lock *shared*, beside other shared holders: what each Slurm array task
/// of a sweep holds, so that a local `sweep` (which takes it exclusively) cannot write the
/// same runs meanwhile. Refused with [`Error::Locked`] while an exclusive holder has it.
pub fn lock_dir_shared(dir: &Path) -> Result<DirLock> {
    Ok(DirLock { file: flock_dir(dir, libc::LOCK_SH)?.0, exclusive: false })
}

/// Opens `dir/.lock` and flocks it with `op` without blocking.
fn flock_dir(dir: &Path, op: libc::c_int) -> Result<(std::fs::File, std::path::PathBuf)> {
    use std::io::Read;
    use std::os::fd::AsRawFd;
    create_dir(dir)?;
    let path = dir.join(".lock");
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| io_err(&path, e))?;
    // SAFETY: flock on a descriptor we own; it is released when the file is closed.
    if unsafe { libc::flock(file.as_raw_fd(), op | libc::LOCK_NB) } != 0 {
        let mut pid = String::new();
        let _ = file.read_to_string(&mut pid);
        let pid = if pid.trim().is_empty() { "unknown".into() } else { pid.trim().to_string() };
        return Err(Error::Locked { dir: dir.display().to_string(), pid });
    }
    Ok((file, path))
}
