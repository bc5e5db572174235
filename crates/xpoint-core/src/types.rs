//! Plain data types shared by every stage: points, keypoints, features and matches.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A 2-D point `(x, y)` in pixels; pixel centres sit at integer coordinates, origin top left.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Column coordinate in pixels.
    pub x: f64,
    /// Row coordinate in pixels.
    pub y: f64,
}

impl Point {
    /// A point at `(x, y)`.
    pub const fn new(x: f64, y: f64) -> Self {
        Point { x, y }
    }

    /// Euclidean distance to `other`.
    pub fn distance(&self, other: &Point) -> f64 {
        ((self.x - other.x).powi(2) + (self.y - other.y).powi(2)).sqrt()
    }

    /// True when both coordinates are finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }

    /// Converts a tensor index `(row, col)` into a point; the one place where the order flips.
    pub fn from_row_col(row: usize, col: usize) -> Self {
        Point {
            x: col as f64,
            y: row as f64,
        }
    }
}

/// One detected keypoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Column in pixels.
    pub x: f32,
    /// Row in pixels.
    pub y: f32,
    /// Detector response (larger is stronger).
    pub score: f32,
    /// Characteristic scale in pixels, for detectors that have one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    /// Orientation in degrees in `[0, 360)`, for detectors that have one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle: Option<f32>,
}

impl Keypoint {
    /// A keypoint without scale or orientation.
    pub fn new(x: f32, y: f32, score: f32) -> Self {
        Keypoint {
            x,
            y,
            score,
            scale: None,
            angle: None,
        }
    }

    /// The keypoint position as a geometry point.
    pub fn point(&self) -> Point {
        Point::new(self.x as f64, self.y as f64)
    }
}

/// A dense row-major `N × dim` matrix of descriptors.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Descriptors {
    dim: usize,
    data: Vec<f32>,
}

impl Descriptors {
    /// Wraps `data` as rows of length `dim`.
    pub fn new(dim: usize, data: Vec<f32>) -> Result<Self> {
        if dim == 0 {
            return Err(Error::invalid("descriptor dim", dim, "must be positive"));
        }
        if !data.len().is_multiple_of(dim) {
            return Err(Error::SizeMismatch {
                what: format!(
                    "descriptor data of length {} is not a multiple of dim {dim}",
                    data.len()
                ),
            });
        }
        Ok(Descriptors { dim, data })
    }

    /// An empty matrix of the given width.
    pub fn empty(dim: usize) -> Self {
        Descriptors {
            dim,
            data: Vec::new(),
        }
    }

    /// Descriptor length.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// The whole row-major buffer.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// Appends one row.
    pub fn push(&mut self, row: &[f32]) -> Result<()> {
        if row.len() != self.dim {
            return Err(Error::SizeMismatch {
                what: format!(
                    "descriptor row of length {} pushed into dim {}",
                    row.len(),
                    self.dim
                ),
            });
        }
        self.data.extend_from_slice(row);
        Ok(())
    }
}

/// Keypoints with optional descriptors (one row per keypoint).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Features {
    /// Detected keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, one row per keypoint, when the detector describes.
    pub descriptors: Option<Descriptors>,
}

impl Features {
    /// Builds features, checking that descriptor rows match keypoints.
    pub fn new(keypoints: Vec<Keypoint>, descriptors: Option<Descriptors>) -> Result<Self> {
        if let Some(d) = &descriptors {
            if d.len() != keypoints.len() {
                return Err(Error::SizeMismatch {
                    what: format!(
                        "{} keypoints but {} descriptor rows",
                        keypoints.len(),
                        d.len()
                    ),
                });
            }
        }
        Ok(Features {
            keypoints,
            descriptors,
        })
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True when there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Keypoint positions as points.
    pub fn points(&self) -> Vec<Point> {
        self.keypoints.iter().map(Keypoint::point).collect()
    }
}

/// A correspondence between keypoint `query` of the first set and `train` of the second.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Match {
    /// Index into the first feature set.
    pub query: usize,
    /// Index into the second feature set.
    pub train: usize,
    /// Descriptor distance (smaller is better).
    pub distance: f32,
}

/// A list of matches between two feature sets.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Matches {
    /// The matches, in the order the matcher produced them.
    pub matches: Vec<Match>,
}

impl Matches {
    /// Number of matches.
    pub fn len(&self) -> usize {
        self.matches.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.matches.is_empty()
    }

    /// The matched positions `(points in a, points in b)`, checking the indices.
    pub fn points(&self, a: &Features, b: &Features) -> Result<(Vec<Point>, Vec<Point>)> {
        let mut pa = Vec::with_capacity(self.len());
        let mut pb = Vec::with_capacity(self.len());
        for m in &self.matches {
            let (Some(ka), Some(kb)) = (a.keypoints.get(m.query), b.keypoints.get(m.train)) else {
                return Err(Error::invalid(
                    "match index",
                    format!("({}, {})", m.query, m.train),
                    "out of range",
                ));
            };
            pa.push(ka.point());
            pb.push(kb.point());
        }
        Ok((pa, pb))
    }
}

/// The spectrum an image was taken in. A pair's first image is optical and its second thermal
/// (the dataset layout's first and second modality, `register A B`'s `A` and `B`); a network
/// with an encoder per spectrum (`model.multispectral`) routes each image by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spectrum {
    /// Visible light (the first image of a pair).
    Optical,
    /// Thermal infrared (the second image of a pair).
    Thermal,
}

impl Spectrum {
    /// The spectrum of a pair's slot: 0 optical, anything else thermal.
    pub fn of_slot(slot: usize) -> Self {
        if slot == 0 {
            Spectrum::Optical
        } else {
            Spectrum::Thermal
        }
    }
}
