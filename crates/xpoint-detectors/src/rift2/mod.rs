//! RIFT2: radiation-variation insensitive feature transform, sped up (Li et al., "RIFT2:
//! Speeding-up RIFT with a new rotation-invariance technique", 2023), as in fidelity §3.2.
//!
//! Pipeline on a gray image `H × W` (0..255, f64):
//! 1. phase congruency with a log-Gabor bank (`nscale × norient` filters) → maximum moment
//!    `M` (`H × W`), min-max normalised to `Mn` ∈ [0, 1];
//! 2. FAST-9/16 on `trunc(Mn · 255)` (u8), strongest `npt` by score (stable);
//! 3. border filter and one orientation per histogram peak of the gradients of `Mn`;
//! 4. maximum index map (`H × W`, argmax over orientations of the amplitude summed over scales)
//!    and a `grid² · nbin` (216-D) descriptor per oriented keypoint.
//!
//! The default reproduces the MATLAB original; `python_compat` reproduces the Python port that
//! the XPoint reference used for its labels (fidelity §9 item 12). Differences (default vs compat):
//! border window `[r, W−r−1]` vs `[r+1, W−r−1]`; disk vs OpenCV-ellipse orientation mask;
//! half-away vs half-even angle-bin rounding; MIM `1..=n` with histogram centres and the
//! `0 → n` wrap fix vs `0..n` with edges `1..=n+1` (value 0 never counted); cell boundaries
//! `round` vs banker's rounding; column-major vs row-major flattening; out-of-image patch
//! samples left out vs read as index 0. Not reproduced in either mode: MATLAB's orientation
//! loop skipping bin 0 (it breaks rotation equivariance). FAST follows OpenCV in both modes:
//! the labels are built from the u8 map and OpenCV's FAST, and MATLAB's float-map
//! `detectFASTFeatures` has no documented exact semantics to reproduce.

mod anms;
pub mod descriptor;
pub mod fast;
mod fast_rows;
mod filter_bank;
pub mod orientation;
mod pc_combine;
mod pc_pixels;
pub mod phase_congruency;
mod spread;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::{Descriptors, Detector, Error, Features, Image, Keypoint, Result};

use descriptor::{DescParams, Describer, IndexMap, Scratch};
use fast::FastCorner;
use phase_congruency::PcParams;

/// Configuration of [`Rift2Detector`]; the defaults are the reference's (fidelity §3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rift2Config {
    /// Number of log-Gabor scales (4).
    pub nscale: usize,
    /// Number of log-Gabor orientations (6).
    pub norient: usize,
    /// Keypoint budget: FAST corners kept before orientation (1000; MATLAB demo: 5000).
    pub npt: usize,
    /// Wavelength of the smallest filter in pixels (3).
    pub min_wavelength: f64,
    /// Wavelength ratio between scales (1.6).
    pub mult: f64,
    /// Radial bandwidth σ/f0 of the log-Gabor filters (0.75).
    pub sigma_onf: f64,
    /// Sharpness of the frequency-spread sigmoid (3).
    pub g: f64,
    /// Noise threshold in standard deviations (1).
    pub k: f64,
    /// Patch size in pixels; the patch and orientation window are `patch_size + 1` wide (96).
    pub patch_size: usize,
    /// Descriptor cells per patch side (6; the reference calls it `no`).
    #[serde(alias = "no")]
    pub grid: usize,
    /// Histogram bins per cell; must equal `norient` (6).
    pub nbin: usize,
    /// Estimate orientations (one keypoint per histogram peak); off gives angle 0 (true).
    pub orientation: bool,
    /// A histogram peak must exceed this fraction of the highest one (0.8).
    pub ori_peak_ratio: f64,
    /// FAST threshold on the u8 map (1).
    pub fast_threshold: u8,
    /// Reproduce the Python port's quirks instead of the MATLAB original (false).
    pub python_compat: bool,
    /// Report keypoints at the sub-pixel peak of their FAST scores (descriptors stay at the
    /// integer pixel) instead of the integer corner (false).
    pub subpixel: bool,
    /// Spread the keypoint budget over a grid of this many cells per side: each cell first
    /// keeps its strongest corners up to an equal share of `npt`, then the strongest of the
    /// rest fill the budget. `null` keeps the strongest `npt` anywhere (the reference).
    pub spread_cells: Option<usize>,
    /// Keep the `npt` corners of largest suppression radius instead of the strongest
    /// (adaptive non-maximal suppression): the radius is the distance to the nearest corner
    /// whose score times this factor (in `(0, 1]`, 0.9 in the original) exceeds the corner's.
    /// `null` (the reference) keeps the strongest; exclusive with `spread_cells`.
    pub anms: Option<f64>,
    /// Quantise the input as the reference's classical-detector wrapper does, truncating
    /// `image · 255` (in f32) to 8 bits, instead of rounding (false), which gives an image
    /// loaded from an 8-bit file its original levels back.
    pub truncate_input: bool,
}

impl Default for Rift2Config {
    fn default() -> Self {
        Rift2Config {
            nscale: 4,
            norient: 6,
            npt: 1000,
            min_wavelength: 3.0,
            mult: 1.6,
            sigma_onf: 0.75,
            g: 3.0,
            k: 1.0,
            patch_size: 96,
            grid: 6,
            nbin: 6,
            orientation: true,
            ori_peak_ratio: 0.8,
            fast_threshold: 1,
            python_compat: false,
            subpixel: false,
            spread_cells: None,
            anms: None,
            truncate_input: false,
        }
    }
}

fn check_f64(key: &str, v: f64, ok: bool, reason: &str) -> Result<()> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(Error::invalid(key, v, reason))
    }
}

impl Rift2Config {
    /// Checks every value's range.
    pub fn check(&self) -> Result<()> {
        if let Some(r) = self.anms {
            check_f64("anms", r, r > 0.0 && r <= 1.0, "must be in (0, 1]")?;
            if self.spread_cells.is_some() {
                return Err(Error::invalid(
                    "anms",
                    r,
                    "cannot be combined with spread_cells: choose one way to spread the budget",
                ));
            }
        }
        if let Some(n) = self.spread_cells {
            xpoint_core::ensure_valid!(
                (1..=64).contains(&n),
                "spread_cells",
                n,
                "must be in 1..=64"
            );
        }
        xpoint_core::ensure_valid!(
            (2..=16).contains(&self.nscale),
            "nscale",
            self.nscale,
            "must be in 2..=16"
        );
        xpoint_core::ensure_valid!(
            (1..=32).contains(&self.norient),
            "norient",
            self.norient,
            "must be in 1..=32"
        );
        xpoint_core::ensure_valid!(self.npt >= 1, "npt", self.npt, "must be at least 1");
        check_f64(
            "min_wavelength",
            self.min_wavelength,
            self.min_wavelength >= 2.0,
            "must be at least 2 pixels (the Nyquist wavelength)",
        )?;
        check_f64("mult", self.mult, self.mult > 1.0, "must be greater than 1")?;
        check_f64(
            "sigma_onf",
            self.sigma_onf,
            self.sigma_onf > 0.0 && self.sigma_onf < 1.0,
            "must be in (0, 1)",
        )?;
        check_f64("g", self.g, self.g >= 0.0, "must be non-negative")?;
        check_f64("k", self.k, self.k >= 0.0, "must be non-negative")?;
        xpoint_core::ensure_valid!(
            self.patch_size >= 2 && self.patch_size.is_multiple_of(2) && self.patch_size <= 1024,
            "patch_size",
            self.patch_size,
            "must be even and in 2..=1024"
        );
        xpoint_core::ensure_valid!(
            self.grid >= 1 && self.grid <= self.patch_size + 1,
            "grid",
            self.grid,
            "must be in 1..=patch_size + 1"
        );
        xpoint_core::ensure_valid!(
            self.nbin == self.norient,
            "nbin",
            self.nbin,
            format!(
                "must equal norient ({}): one bin per MIM orientation",
                self.norient
            )
        );
        check_f64(
            "ori_peak_ratio",
            self.ori_peak_ratio,
            self.ori_peak_ratio > 0.0 && self.ori_peak_ratio <= 1.0,
            "must be in (0, 1]",
        )?;
        xpoint_core::ensure_valid!(
            self.fast_threshold <= 254,
            "fast_threshold",
            self.fast_threshold,
            "must be at most 254"
        );
        Ok(())
    }

    /// The phase-congruency parameters of this config.
    pub fn pc_params(&self) -> PcParams {
        PcParams {
            nscale: self.nscale,
            norient: self.norient,
            min_wavelength: self.min_wavelength,
            mult: self.mult,
            sigma_onf: self.sigma_onf,
            g: self.g,
            k: self.k,
            cut_off: 0.5,
        }
    }

    /// Descriptor length `grid² · nbin` (216 for the defaults).
    pub fn descriptor_dim(&self) -> usize {
        self.grid * self.grid * self.nbin
    }
}

xpoint_core::component! {
    name: "rift2",
    summary: "RIFT2: phase-congruency FAST keypoints with rotation-invariant MIM descriptors (216-D)",
    example: "type: rift2\nnpt: 1000\n",
    impl DetectorConfig for Rift2Config {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            self.check()
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Detector>> {
            Ok(Box::new(Rift2Detector::new(self.clone())?))
        }
    }
}

/// Intermediate maps of one image, exposed for tests and visualisation.
#[derive(Clone, Debug)]
pub struct Rift2Maps {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Normalised max moment `Mn` ∈ [0, 1], row-major `H × W`.
    pub pc_max: Vec<f64>,
    /// `trunc(Mn · 255)`, the map FAST runs on.
    pub pc_u8: Vec<u8>,
    /// Maximum index map, values `0..norient`, row-major `H × W`.
    pub mim: Vec<u8>,
}

/// Gray levels 0..255 of `image`, row-major: gray inputs give `round(v · 255)` (exact for 8-bit
/// files), or with `truncate` the reference's `trunc(v · 255)` in f32; RGB inputs are quantised to 8 bits and converted with OpenCV's fixed-point
/// `BGR2GRAY` (weights 4899, 9617, 1868 over 2¹⁴, rounded), as the reference's `cvtColor` does.
pub fn gray_levels(image: &Image, truncate: bool) -> Vec<f64> {
    let q = |v: f32| {
        if truncate {
            f64::from((v.clamp(0.0, 1.0) * 255.0) as u8)
        } else {
            (f64::from(v).clamp(0.0, 1.0) * 255.0).round()
        }
    };
    if image.channels() == 3 {
        image
            .data()
            .par_chunks_exact(3)
            .map(|p| {
                let (r, g, b) = (q(p[0]) as u32, q(p[1]) as u32, q(p[2]) as u32);
                f64::from((r * 4899 + g * 9617 + b * 1868 + (1 << 13)) >> 14)
            })
            .collect()
    } else {
        image.data().par_iter().map(|&v| q(v)).collect()
    }
}

/// Phase congruency maps of `image`; `None` for a constant image (no structure at all).
pub fn compute_maps(image: &Image, cfg: &Rift2Config) -> Option<Rift2Maps> {
    let (w, h) = (image.width(), image.height());
    let gray = gray_levels(image, cfg.truncate_input);
    let (lo, hi) = min_max(&gray);
    if hi <= lo {
        return None;
    }
    let pc = phase_congruency::phase_congruency(gray, w, h, &cfg.pc_params());
    let (lo, hi) = min_max(&pc.max_moment);
    if hi.is_nan() || hi <= lo {
        return None;
    }
    let scale = 1.0 / (hi - lo);
    let mut pc_max = pc.max_moment;
    let mut pc_u8 = vec![0u8; w * h];
    pc_max
        .par_chunks_mut(1 << 14)
        .zip(pc_u8.par_chunks_mut(1 << 14))
        .for_each(|(m, u)| {
            for (v, u) in m.iter_mut().zip(u) {
                *v = (*v - lo) * scale;
                *u = (*v * 255.0) as u8;
            }
        });
    Some(Rift2Maps {
        width: w,
        height: h,
        pc_max,
        pc_u8,
        mim: pc.mim,
    })
}

/// The smallest and largest value, NaNs ignored, by chunks in parallel: `min` and `max` are
/// associative, so this is the sequential scan's pair (up to the sign of a zero).
fn min_max(v: &[f64]) -> (f64, f64) {
    let none = (f64::INFINITY, f64::NEG_INFINITY);
    v.par_chunks(1 << 14)
        .map(|c| c.iter().fold(none, |(lo, hi), &x| (lo.min(x), hi.max(x))))
        .reduce(|| none, |a, b| (a.0.min(b.0), a.1.max(b.1)))
}

/// FAST corners of the u8 map, strongest first (stable, so ties keep row-major order),
/// at most `npt`.
pub fn fast_keypoints(maps: &Rift2Maps, cfg: &Rift2Config) -> Vec<FastCorner> {
    let mut c = fast::fast_9_16(
        &maps.pc_u8,
        maps.width,
        maps.height,
        cfg.fast_threshold,
        true,
    );
    c.sort_by_key(|k| std::cmp::Reverse(k.score));
    match (cfg.spread_cells, cfg.anms) {
        (Some(n), _) if c.len() > cfg.npt => spread::spread(c, cfg.npt, n, maps.width, maps.height),
        (_, Some(r)) => anms::anms(c, cfg.npt, r, maps.width, maps.height),
        _ => {
            c.truncate(cfg.npt);
            c
        }
    }
}

/// The RIFT2 detector and descriptor.
#[derive(Debug, Clone)]
pub struct Rift2Detector {
    cfg: Rift2Config,
}

impl Rift2Detector {
    /// A detector for a validated config.
    pub fn new(cfg: Rift2Config) -> Result<Self> {
        cfg.check()?;
        Ok(Rift2Detector { cfg })
    }

    /// The config in use.
    pub fn config(&self) -> &Rift2Config {
        &self.cfg
    }

    /// The features of an image given its maps; none for an image without structure.
    fn features_of(&self, maps: Option<&Rift2Maps>) -> Result<Features> {
        match maps {
            Some(maps) => self.describe_maps(maps),
            None => Features::new(
                Vec::new(),
                Some(Descriptors::empty(self.cfg.descriptor_dim())),
            ),
        }
    }

    /// The FAST corners that fit a description window, each with its orientation peaks (a
    /// corner with several is repeated, one with none is dropped).
    fn oriented_corners(&self, maps: &Rift2Maps) -> Vec<(FastCorner, f64)> {
        let cfg = &self.cfg;
        let (w, h) = (maps.width, maps.height);
        let r = cfg.patch_size / 2;
        let corners: Vec<FastCorner> = fast_keypoints(maps, cfg)
            .into_iter()
            .filter(|c| orientation::fits(c.x, c.y, w, h, r, cfg.python_compat))
            .collect();
        if cfg.orientation {
            let grads = orientation::gradients(&maps.pc_max, w, h, cfg.python_compat);
            let weights = orientation::window_weights(r, !cfg.python_compat);
            let points: Vec<(usize, usize)> = corners.iter().map(|c| (c.x, c.y)).collect();
            let per =
                orientation::peak_angles_all(&grads, &weights, &points, r, cfg.ori_peak_ratio);
            corners
                .iter()
                .zip(per)
                .flat_map(|(c, a)| a.into_iter().map(move |a| (*c, a)))
                .collect()
        } else {
            corners.iter().map(|c| (*c, 0.0)).collect()
        }
    }

    /// The keypoint of an oriented corner.
    fn keypoint_of(&self, maps: &Rift2Maps, c: &FastCorner, angle: f64) -> Keypoint {
        let (dx, dy) = if self.cfg.subpixel {
            fast::subpixel_offset(&maps.pc_u8, maps.width, maps.height, c.x, c.y)
        } else {
            (0.0, 0.0)
        };
        let mut kp = Keypoint::new(
            (c.x as f64 + dx) as f32,
            (c.y as f64 + dy) as f32,
            c.score as f32,
        );
        kp.angle = Some(angle as f32);
        kp
    }

    /// The keypoints of [`describe_maps`](Self::describe_maps), without the description.
    pub fn keypoints_of_maps(&self, maps: &Rift2Maps) -> Vec<Keypoint> {
        self.oriented_corners(maps)
            .iter()
            .map(|(c, a)| self.keypoint_of(maps, c, *a))
            .collect()
    }

    /// Orientation and description, given the maps of the image.
    pub fn describe_maps(&self, maps: &Rift2Maps) -> Result<Features> {
        let cfg = &self.cfg;
        let (w, h) = (maps.width, maps.height);
        let r = cfg.patch_size / 2;
        let oriented = self.oriented_corners(maps);
        let describer = Describer::new(DescParams {
            radius: r,
            grid: cfg.grid,
            nbin: cfg.nbin,
            python_compat: cfg.python_compat,
        });
        let map = IndexMap::new(&maps.mim, w, h);
        let rows: Vec<Vec<f32>> = oriented
            .par_iter()
            .map_init(Scratch::default, |scratch, (c, a)| {
                describer.describe(&map, (c.x as f64, c.y as f64), *a, scratch)
            })
            .collect();
        let mut desc = Descriptors::empty(cfg.descriptor_dim());
        let mut keypoints = Vec::with_capacity(oriented.len());
        for ((c, a), row) in oriented.iter().zip(&rows) {
            desc.push(row)?;
            keypoints.push(self.keypoint_of(maps, c, *a));
        }
        Features::new(keypoints, Some(desc))
    }
}

impl Detector for Rift2Detector {
    fn prepare(&self, width: usize, height: usize) -> Result<()> {
        phase_congruency::prepare(width, height, &self.cfg.pc_params());
        Ok(())
    }

    /// Phase congruency of one image after the other, each on every thread, so that the
    /// second reuses the first's buffers (a third less memory than both at once, and fewer
    /// fresh pages to fault in); then both descriptions at the same time. The same features as
    /// two [`detect`](Detector::detect) calls.
    fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        for image in [first, second] {
            check_finite(image)?;
        }
        let maps = [first, second].map(|image| compute_maps(image, &self.cfg));
        let [ma, mb] = &maps;
        let (a, b) = rayon::join(
            || self.features_of(ma.as_ref()),
            || self.features_of(mb.as_ref()),
        );
        Ok((a?, b?))
    }

    fn detect(&self, image: &Image) -> Result<Features> {
        check_finite(image)?;
        self.features_of(compute_maps(image, &self.cfg).as_ref())
    }

    fn keypoints(&self, image: &Image) -> Result<Vec<Keypoint>> {
        check_finite(image)?;
        Ok(compute_maps(image, &self.cfg)
            .map(|maps| self.keypoints_of_maps(&maps))
            .unwrap_or_default())
    }
}

fn check_finite(image: &Image) -> Result<()> {
    if image.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFinite("RIFT2 input image".into()))
    }
}
