//! Atomic file output: write to a temporary file beside the target, then rename.
//!
//! A run killed at any moment leaves either the old file or the new one, never a torn file.
//! Temporary names are unique per process and per write, so concurrent writers of one target
//! (two processes on one `--out`, or two threads) never share a temporary file: the last
//! rename wins whole. The folder is synced after the rename, so the new name survives a crash.
//! A writer killed mid-write leaves its temporary file behind; the next successful write of
//! the same target removes the temporaries of writers whose process is gone, so a rerun that
//! rewrites its outputs also clears what a killed run left.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{Error, Result};

/// Writes started by this process, numbering their temporary files.
static WRITES: AtomicU64 = AtomicU64::new(0);

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    path.with_file_name(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

/// Removes the temporary files of `path` (`.NAME.PID.N.tmp`) whose writer process is gone:
/// what a killed run left. Live writers' files, this process's included, are kept.
fn remove_stale_temporaries(path: &Path) {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return;
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let prefix = format!(".{name}.");
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(rest) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|n| n.strip_suffix(".tmp"))
        else {
            continue;
        };
        // `PID.N` exactly: a longer target name that starts like this one does not parse.
        let ids = rest
            .split_once('.')
            .and_then(|(pid, n)| Some((pid.parse::<u32>().ok()?, n.parse::<u64>().ok()?)));
        if let Some((pid, _)) = ids {
            if pid != std::process::id() && process_gone(pid) {
                let _ = fs::remove_file(entry.path());
            }
        }
    }
}

/// Whether process `pid` has ended (Linux: no `/proc/PID`); elsewhere it cannot be told, so
/// nothing is treated as gone.
fn process_gone(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc/self").exists() && !Path::new("/proc").join(pid.to_string()).exists()
    } else {
        false
    }
}

/// Makes a rename in `path`'s folder durable (a no-op where folders cannot be opened).
fn sync_parent(path: &Path) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `bytes` to `path` atomically, creating parent folders.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes through `f` into a temporary file, syncs it, and renames it over `path`.
pub fn write_atomic_with(
    path: impl AsRef<Path>,
    f: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let path = path.as_ref();
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let tmp = temp_path(path);
    let result = (|| {
        let mut file = fs::File::create(&tmp)?;
        f(&mut file)?;
        file.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    sync_parent(path);
    remove_stale_temporaries(path);
    Ok(())
}

/// For writers that need a path rather than a `Write`: `f` writes the temporary file it is
/// given, which is then synced and renamed over `path`; on failure it is removed.
pub fn write_atomic_to_path(
    path: impl AsRef<Path>,
    f: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let path = path.as_ref();
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let tmp = temp_path(path);
    let result = f(&tmp).and_then(|()| {
        // Write access: Windows refuses to flush a read-only handle.
        fs::OpenOptions::new()
            .write(true)
            .open(&tmp)
            .and_then(|file| file.sync_all())
            .and_then(|()| fs::rename(&tmp, path))
            .map_err(|e| Error::io(path, e))
    });
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    } else {
        sync_parent(path);
        remove_stale_temporaries(path);
    }
    result
}

/// Serialises `value` as pretty JSON into `path` atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: impl AsRef<Path>, value: &T) -> Result<()> {
    let path = path.as_ref();
    let text = serde_json::to_vec_pretty(value)
        .map_err(|e| Error::msg(format!("{}: cannot encode JSON: {e}", path.display())))?;
    write_atomic(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_replaces_without_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/out.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = fs::read_dir(p.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "temporary file left behind: {names:?}");
    }

    #[test]
    fn concurrent_writers_never_tear_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("shared.json");
        // Each write is 64 KiB of one letter: a shared temporary file would mix letters or
        // make a rename fail.
        std::thread::scope(|scope| {
            for t in 0..8u8 {
                let p = &p;
                scope.spawn(move || {
                    for _ in 0..25 {
                        write_atomic(p, &vec![b'a' + t; 1 << 16]).unwrap();
                    }
                });
            }
        });
        let bytes = fs::read(&p).unwrap();
        assert_eq!(bytes.len(), 1 << 16);
        assert!(bytes.iter().all(|&b| b == bytes[0]), "torn file");
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temporary files left"
        );
    }

    #[test]
    fn path_writer_replaces_or_cleans_up() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.bin");
        write_atomic_to_path(&p, |tmp| {
            fs::write(tmp, b"new").map_err(|e| Error::io(tmp, e))
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new");
        let err = write_atomic_to_path(&p, |tmp| {
            fs::write(tmp, b"torn").map_err(|e| Error::io(tmp, e))?;
            Err(Error::msg("boom"))
        });
        assert!(err.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_write_clears_what_killed_writers_left() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.json");
        // A process id that no live process has: beyond Linux's pid_max.
        let dead = dir.path().join(".out.json.4294967295.0.tmp");
        let mine = dir
            .path()
            .join(format!(".out.json.{}.99.tmp", std::process::id()));
        let other = dir.path().join(".out.json.x.4294967295.0.tmp");
        for f in [&dead, &mine, &other] {
            fs::write(f, b"torn").unwrap();
        }
        write_atomic(&p, b"new").unwrap();
        assert_eq!(dead.exists(), !cfg!(target_os = "linux"));
        assert!(mine.exists() && other.exists());
        assert_eq!(fs::read(&p).unwrap(), b"new");
    }

    #[test]
    fn failing_writer_keeps_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        write_atomic(&p, b"old").unwrap();
        let err = write_atomic_with(&p, |_| Err(std::io::Error::other("boom"))).unwrap_err();
        assert!(err.to_string().contains("out.txt"));
        assert_eq!(fs::read(&p).unwrap(), b"old");
    }
}
