//! The per-pair result cache beside a report: JSON lines, a header line first, then one line
//! per finished pair, synced as written. A killed run leaves at most a torn last line, which
//! the next run cuts off; pairs already present are not evaluated again.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Result};

#[derive(Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Header {
    xpoint_eval_cache: u32,
    /// Hash of the config, test set and metric settings the results belong to.
    fingerprint: String,
}

/// FNV-1a of `text`, in hex: the cache key of everything a cached row depends on.
pub fn fingerprint_of(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.as_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// A bar over `n` pairs (hidden unless `show`), in the style of every evaluation.
pub fn pair_bar(n: usize, show: bool) -> indicatif::ProgressBar {
    let bar = if show {
        indicatif::ProgressBar::new(n as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} pairs, {per_sec}, eta {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// A row of a result cache, keyed by its pair's name.
pub trait CachedRow: Serialize + DeserializeOwned {
    /// The pair the row belongs to.
    fn key(&self) -> &str;
}

/// An open cache: the results read back and a handle to append new ones.
pub struct ResultCache {
    path: PathBuf,
    file: File,
}

impl ResultCache {
    /// Opens (or creates) the cache at `path` for runs with `fingerprint`, returning the
    /// results already in it by pair name. A cache of other settings is an error, not
    /// silently mixed in.
    pub fn open<R: CachedRow>(
        path: &Path,
        fingerprint: &str,
    ) -> Result<(Self, BTreeMap<String, R>)> {
        let header = Header {
            xpoint_eval_cache: 1,
            fingerprint: fingerprint.into(),
        };
        let mut done = BTreeMap::new();
        let mut keep = 0usize;
        if path.exists() {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let bad = |no: usize, e: serde_json::Error| {
                Error::msg(format!("{}: line {}: {e}", path.display(), no + 1))
            };
            for (no, line) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
                if !line.ends_with(b"\n") {
                    // A torn last line: the pair in flight when a run was killed.
                    break;
                }
                if no == 0 {
                    let found: Header = serde_json::from_slice(line).map_err(|e| bad(no, e))?;
                    if found != header {
                        return Err(Error::msg(format!(
                            "{}: cached results of another config, test set or metric settings; \
                             delete the file (or choose another output folder) to start over",
                            path.display()
                        )));
                    }
                } else {
                    let r: R = serde_json::from_slice(line).map_err(|e| bad(no, e))?;
                    done.insert(r.key().to_string(), r);
                }
                keep += line.len();
            }
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        file.set_len(keep as u64).map_err(|e| Error::io(path, e))?;
        let mut cache = ResultCache {
            path: path.to_path_buf(),
            file,
        };
        cache
            .file
            .seek(std::io::SeekFrom::End(0))
            .map_err(|e| Error::io(path, e))?;
        if keep == 0 {
            done.clear();
            cache.append_json(&header)?;
        }
        Ok((cache, done))
    }

    /// Appends one pair's result and syncs it to disk.
    pub fn append<R: CachedRow>(&mut self, result: &R) -> Result<()> {
        self.append_json(result)
    }

    fn append_json<T: Serialize>(&mut self, value: &T) -> Result<()> {
        let mut line = serde_json::to_vec(value)
            .map_err(|e| Error::msg(format!("{}: cannot encode: {e}", self.path.display())))?;
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|_| self.file.sync_data())
            .map_err(|e| Error::io(&self.path, e))
    }
}
