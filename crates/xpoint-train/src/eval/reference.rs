//! `eval.protocol: reference`: the reference benchmark's way of turning a detector's output
//! into the keypoints and descriptors it measures (fidelity §7.1, §7.2, §7.5), for learned and
//! classical detectors alike.
//!
//! Every detector goes through a probability map `H×W`. A learned detector's is its network's;
//! a classical detector's is 1 at each keypoint's pixel (or its own detection map, such as
//! SURF's smoothed one), with its descriptors written into a dense `H×W×D` map in keypoint
//! order, so the last one on a pixel wins. Matching and the homography use the keypoints of
//! the map multiplied by the valid mask, after NMS; repeatability uses NMS on the unmasked map
//! with the mask applied afterwards. Descriptors of a classical detector are then sampled
//! bilinearly from its dense map at the reference's `align_corners` positions.

use std::collections::HashMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use xpoint_core::pipeline::{Pipeline, Registration, Timings};
use xpoint_core::traits::{Detector, ProbMap};
use xpoint_core::{Descriptors, Error, Features, Image, Keypoint, Result, Spectrum};
use xpoint_geometry::warp::{taps, GridSampleOptions, Interpolation, Mask, Padding};

use super::evaluate::{pixel_of, Registered};
use super::test_set::MaterialisedPair;

/// IoU above which one NMS box suppresses another (the reference's 0.1, fidelity §2.5).
const NMS_IOU: f32 = 0.1;

/// How the test-set evaluation turns detections into the metrics' inputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalProtocol {
    /// Ours: keypoints as the detector gives them, those outside the valid mask dropped, then
    /// the pipeline's matching and estimate with its `min_inliers`.
    #[default]
    Native,
    /// The reference benchmark's (fidelity §7.5): every detector through a masked probability
    /// map and box NMS, and every estimate of four or more matches counted.
    Reference,
}

impl EvalProtocol {
    /// The name written in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            EvalProtocol::Native => "native",
            EvalProtocol::Reference => "reference",
        }
    }
}

/// Extraction from a classical detector's map under [`EvalProtocol::Reference`] (a learned
/// detector keeps its own settings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassicalExtract {
    /// Side of the NMS box in pixels (8); 0 disables NMS.
    pub nms_size: usize,
    /// Pixels above this count (0.015).
    pub detection_threshold: f32,
}

impl Default for ClassicalExtract {
    fn default() -> Self {
        ClassicalExtract {
            nms_size: 8,
            detection_threshold: 0.015,
        }
    }
}

/// One image as the reference's benchmark sees it.
#[derive(Debug)]
pub(super) struct Detection {
    /// Keypoints of the masked map after NMS, with descriptors: what is matched.
    pub features: Features,
    /// Keypoint pixels `(x, y)` of the unmasked map after NMS, then masked: what
    /// repeatability counts.
    pub pixels: Vec<(i64, i64)>,
}

/// Registers `pair` the reference's way: detection through the maps, the pipeline's matcher,
/// and its rejector on every match set (four or more matches give an estimate whatever its
/// inlier count; the rejector itself refuses fewer). Returns the repeatability pixels too.
pub(super) fn register(
    pipeline: &Pipeline,
    pair: &MaterialisedPair,
    classical: &ClassicalExtract,
) -> Result<Registered> {
    if !pipeline.pool.is_empty() || pipeline.guided.is_some() {
        return Err(Error::invalid(
            "eval.protocol",
            "reference",
            "the reference has one detector and no guided matching: remove `infer.pool` and \
             `infer.guided`, or evaluate with `protocol: native`",
        ));
    }
    let det = pipeline.detector.as_ref();
    // The first image is optical, the second thermal (an encoder each, for some networks).
    let optical = det.for_spectrum(Spectrum::Optical);
    let thermal = det.for_spectrum(Spectrum::Thermal);
    let (da, db) = (
        optical.as_deref().unwrap_or(det),
        thermal.as_deref().unwrap_or(det),
    );
    let t0 = Instant::now();
    da.prepare(pair.first.width(), pair.first.height())?;
    db.prepare(pair.second.width(), pair.second.height())?;
    let (a, b) = rayon::join(
        || detect(da, &pair.first, &pair.masks[0], classical),
        || detect(db, &pair.second, &pair.masks[1], classical),
    );
    let (a, b) = (a?, b?);
    let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let matches = pipeline.matcher.match_features(&a.features, &b.features)?;
    let match_ms = t1.elapsed().as_secs_f64() * 1e3;
    let t2 = Instant::now();
    let (src, dst) = matches.points(&a.features, &b.features)?;
    let estimate = pipeline.rejector.estimate(&src, &dst)?;
    let estimate_ms = t2.elapsed().as_secs_f64() * 1e3;
    let reg = Registration {
        first: a.features,
        second: b.features,
        matches,
        estimate,
        timings: Timings {
            detect_ms,
            match_ms,
            estimate_ms,
        },
    };
    Ok((reg, [a.pixels, b.pixels]))
}

/// One image's [`Detection`]: through the detector's own map when it has one (the learned
/// detector, one inference for both maps), else through the map of its keypoints.
pub(super) fn detect(
    detector: &dyn Detector,
    image: &Image,
    mask: &Mask,
    classical: &ClassicalExtract,
) -> Result<Detection> {
    let (w, h) = (image.width(), image.height());
    if (mask.width(), mask.height()) != (w, h) {
        return Err(Error::SizeMismatch {
            what: format!(
                "valid mask {}x{} for a {w}x{h} image",
                mask.width(),
                mask.height()
            ),
        });
    }
    let derive = |p: &ProbMap| vec![p.clone(), masked(p, mask)];
    if let Some(found) = detector.detect_from_maps(image, &derive)? {
        let [unmasked, features]: [Features; 2] = found.try_into().map_err(|v: Vec<_>| {
            Error::msg(format!(
                "the detector gave {} feature sets for 2 maps",
                v.len()
            ))
        })?;
        let pixels = unmasked
            .keypoints
            .iter()
            .map(|k| pixel_of(k.x, k.y))
            .filter(|&p| valid(mask, p))
            .collect();
        return Ok(Detection { features, pixels });
    }
    let found = detector.detect(image)?;
    // From the features at hand: SURF's smoothed map needs only their positions.
    let map = match detector.detection_map_of(&found, w, h)? {
        Some(m) if (m.width, m.height) == (w, h) && m.data.len() == w * h => m,
        Some(m) => {
            return Err(Error::SizeMismatch {
                what: format!("detection map {}x{} for a {w}x{h} image", m.width, m.height),
            })
        }
        None => binary_map(&found.keypoints, w, h),
    };
    let nms = |p: &ProbMap| {
        xpoint_model::box_nms(
            &p.data,
            h,
            w,
            classical.nms_size,
            classical.detection_threshold,
            NMS_IOU,
        )
    };
    let pixels = nms(&map)
        .into_iter()
        .map(|(r, c, _)| (c as i64, r as i64))
        .filter(|&p| valid(mask, p))
        .collect();
    let mut kept = nms(&masked(&map, mask));
    // Row-major, as the reference's `nonzero` lists them.
    kept.sort_by_key(|&(r, c, _)| r * w + c);
    let keypoints: Vec<Keypoint> = kept
        .into_iter()
        .map(|(r, c, s)| Keypoint::new(c as f32, r as f32, s))
        .collect();
    let descriptors = match &found.descriptors {
        Some(d) => Some(DenseDescriptors::new(&found.keypoints, d, w, h).sample(&keypoints)?),
        None => None,
    };
    Ok(Detection {
        features: Features::new(keypoints, descriptors)?,
        pixels,
    })
}

fn valid(mask: &Mask, (x, y): (i64, i64)) -> bool {
    x >= 0 && y >= 0 && mask.get(x as usize, y as usize)
}

/// `map` times the valid mask.
fn masked(map: &ProbMap, mask: &Mask) -> ProbMap {
    let data = map
        .data
        .iter()
        .zip(mask.data())
        .map(|(&p, &m)| if m != 0 { p } else { 0.0 })
        .collect();
    ProbMap {
        width: map.width,
        height: map.height,
        data,
    }
}

/// 1 at each keypoint's pixel (NumPy rounding; pixels off the image are left out, fidelity
/// §3.1 step 3).
fn binary_map(keypoints: &[Keypoint], w: usize, h: usize) -> ProbMap {
    let mut map = ProbMap::zeros(w, h);
    for k in keypoints {
        if let Some(i) = index_of(k, w, h) {
            map.data[i] = 1.0;
        }
    }
    map
}

/// The row-major pixel index of a keypoint, if it falls on the image.
fn index_of(k: &Keypoint, w: usize, h: usize) -> Option<usize> {
    let (x, y) = pixel_of(k.x, k.y);
    ((0..w as i64).contains(&x) && (0..h as i64).contains(&y)).then(|| y as usize * w + x as usize)
}

/// The reference's dense `H×W×D` descriptor map of a classical detector, held sparsely: the
/// descriptor row written last to each pixel (zero elsewhere).
pub(super) struct DenseDescriptors<'a> {
    width: usize,
    height: usize,
    rows: &'a Descriptors,
    at: HashMap<usize, usize>,
}

impl<'a> DenseDescriptors<'a> {
    /// Writes `rows[i]` at the pixel of `keypoints[i]`, in order.
    pub fn new(keypoints: &[Keypoint], rows: &'a Descriptors, width: usize, height: usize) -> Self {
        let at = keypoints
            .iter()
            .enumerate()
            .filter_map(|(i, k)| Some((index_of(k, width, height)?, i)))
            .collect();
        DenseDescriptors {
            width,
            height,
            rows,
            at,
        }
    }

    /// The map bilinearly sampled at keypoint `k` as the reference's `interpolate_descriptors`
    /// does (`grid_sample`, `align_corners = true`, at `(x·(W−1)/W, y·(H−1)/H)`, fidelity
    /// §7.2), before normalisation: neighbouring pixels' descriptors and zeros mix in.
    pub fn interpolate(&self, k: &Keypoint) -> Vec<f32> {
        let (hw, ww) = (self.height as f32 / 2.0, self.width as f32 / 2.0);
        let (gx, gy) = (k.x / ww - 1.0, k.y / hw - 1.0);
        let opts = GridSampleOptions::new(Interpolation::Bilinear, Padding::Zeros, true);
        let t = taps::<f64>(f64::from(gx), f64::from(gy), self.width, self.height, opts);
        let mut v = vec![0.0f64; self.rows.dim()];
        for (idx, weight) in t.idx.iter().zip(&t.weight).take(t.len) {
            if let Some(&r) = self.at.get(idx) {
                for (o, d) in v.iter_mut().zip(self.rows.row(r)) {
                    *o += weight * f64::from(*d);
                }
            }
        }
        v.into_iter().map(|x| x as f32).collect()
    }

    /// [`interpolate`](Self::interpolate) at every keypoint, each row L2-normalised (a zero row
    /// stays zero, as with PyTorch's `normalize`).
    pub fn sample(&self, keypoints: &[Keypoint]) -> Result<Descriptors> {
        let mut out = Descriptors::empty(self.rows.dim());
        for k in keypoints {
            let v = self.interpolate(k);
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
            out.push(&v.iter().map(|x| x / norm).collect::<Vec<_>>())?;
        }
        Ok(out)
    }
}
