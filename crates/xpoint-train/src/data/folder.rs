//! The folder layout: `<root>/<first>/<name>` and `<root>/<second>/<name>`, or `<root>/images/`
//! alone (both slots read the same file).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use xpoint_core::{Error, Image, Result};

use super::{ImagePair, PairDataset};

/// Modality folder pairs tried in order when none is given.
pub const KNOWN_MODALITIES: [[&str; 2]; 5] = [
    ["optical", "thermal"],
    ["vis", "ir"],
    ["visible", "infrared"],
    ["rgb", "thermal"],
    ["images", "images"],
];

const EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff"];

/// A folder dataset, checked at open: the same image names in both modality folders and the
/// same size within each pair.
#[derive(Clone, Debug)]
pub struct FolderPairs {
    root: PathBuf,
    modalities: [String; 2],
    names: Vec<String>,
}

fn image_names(dir: &Path) -> Result<BTreeSet<String>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut names = BTreeSet::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        if is_image && path.is_file() {
            if let Some(n) = path.file_name().and_then(|n| n.to_str()) {
                names.insert(n.to_string());
            }
        }
    }
    Ok(names)
}

impl FolderPairs {
    /// Opens `root` with the modality folders `modalities` (or the first known pair present).
    /// Errors name both files when a partner is missing or a pair's sizes differ.
    pub fn open(root: impl AsRef<Path>, modalities: Option<[&str; 2]>) -> Result<Self> {
        let root = root.as_ref();
        if !root.is_dir() {
            return Err(Error::msg(format!(
                "{}: dataset folder not found",
                root.display()
            )));
        }
        let [a, b] = match modalities {
            Some(m) => m,
            None => *KNOWN_MODALITIES
                .iter()
                .find(|[a, b]| root.join(a).is_dir() && root.join(b).is_dir())
                .ok_or_else(|| {
                    let known: Vec<String> = KNOWN_MODALITIES.iter().map(|m| m.join("+")).collect();
                    Error::msg(format!(
                        "{}: no modality folders found (tried {}); name them explicitly",
                        root.display(),
                        known.join(", ")
                    ))
                })?,
        };
        let (da, db) = (root.join(a), root.join(b));
        let (na, nb) = (image_names(&da)?, image_names(&db)?);
        if let Some(n) = na.symmetric_difference(&nb).next() {
            let (have, miss) = if na.contains(n) {
                (&da, &db)
            } else {
                (&db, &da)
            };
            return Err(Error::msg(format!(
                "{} has no partner: {} is missing",
                have.join(n).display(),
                miss.join(n).display()
            )));
        }
        for n in &na {
            let (pa, pb) = (da.join(n), db.join(n));
            let size = |p: &Path| {
                image::image_dimensions(p)
                    .map_err(|e| Error::image(p, format!("cannot read size: {e}")))
            };
            let (sa, sb) = (size(&pa)?, size(&pb)?);
            if sa != sb {
                return Err(size_mismatch(&pa, sa, &pb, sb));
            }
        }
        Ok(FolderPairs {
            root: root.to_path_buf(),
            modalities: [a.to_string(), b.to_string()],
            names: na.into_iter().collect(),
        })
    }

    /// The two image files of `name`.
    pub fn paths(&self, name: &str) -> [PathBuf; 2] {
        [
            self.root.join(&self.modalities[0]).join(name),
            self.root.join(&self.modalities[1]).join(name),
        ]
    }
}

fn size_mismatch(pa: &Path, sa: (u32, u32), pb: &Path, sb: (u32, u32)) -> Error {
    Error::SizeMismatch {
        what: format!(
            "{} is {}x{} but {} is {}x{}",
            pa.display(),
            sa.0,
            sa.1,
            pb.display(),
            sb.0,
            sb.1
        ),
    }
}

impl PairDataset for FolderPairs {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn modalities(&self) -> [String; 2] {
        self.modalities.clone()
    }

    fn load(&self, name: &str) -> Result<ImagePair> {
        if !self.names.iter().any(|n| n == name) {
            return Err(Error::msg(format!(
                "{}: no pair named {name:?}",
                self.root.display()
            )));
        }
        let [pa, pb] = self.paths(name);
        let (first, second) = (Image::load_gray(&pa)?, Image::load_gray(&pb)?);
        let (sa, sb) = (
            (first.width(), first.height()),
            (second.width(), second.height()),
        );
        if sa != sb {
            let c = |s: (usize, usize)| (s.0 as u32, s.1 as u32);
            return Err(size_mismatch(&pa, c(sa), &pb, c(sb)));
        }
        Ok(ImagePair {
            name: name.to_string(),
            first,
            second,
        })
    }
}
