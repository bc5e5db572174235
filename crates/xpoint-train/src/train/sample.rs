//! Training samples (fidelity §6.2): random crop of an aligned pair, optional same/cross-spectrum
//! pairing, photometric augmentation, homographic augmentation of one random slot with its
//! valid mask, label maps, and the homography-regression target (§5.4); then batching.
//!
//! The default is the correct behaviour; one flag per quirk reproduces the reference's bugs
//! (fidelity §9 items 1, 3 and 19).

use crate::config::TrainConfig;
use candle_core::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Error, Homography, Image, Point, Result, Spectrum};
use xpoint_geometry::sample_homography;
use xpoint_geometry::warp::{valid_mask, warp_perspective, Border, Interpolation, Mask};

use super::augment::photometric;
use super::upscale::upscale_pair;
use crate::data::ImagePair;
use crate::labels::PairLabels;

/// One training pair after cropping and augmentation. Slot 0 is the first image, slot 1 the
/// second; all maps are `height × width`, row-major.
#[derive(Clone, Debug)]
pub struct Sample {
    /// The pair's name.
    pub name: String,
    /// The two crops, gray in `[0, 1]`.
    pub images: [Image; 2],
    /// Keypoint maps (1 at a label, else 0).
    pub keypoints: [Vec<f32>; 2],
    /// Valid masks (all valid for the unwarped slot).
    pub valid: [Mask; 2],
    /// Per-slot homography from the common (cropped, unwarped) frame; one is the identity.
    pub homographies: [Homography; 2],
    /// Whether each slot holds the first modality's (optical) image, the second's (thermal)
    /// otherwise: the encoder it goes through in a multispectral model.
    pub is_first: [bool; 2],
    /// The homography-regression target (corner displacements, 8 values), when asked for.
    pub hom_target: Option<[f32; 8]>,
}

/// Builds [`Sample`]s from pairs and their labels with the `train` settings.
#[derive(Clone, Debug)]
pub struct SampleBuilder {
    cfg: TrainConfig,
    multiple: usize,
    hom_target: bool,
}

impl SampleBuilder {
    /// `multiple`: the encoder's input multiple (crops are floored to it); `hom_target`:
    /// compute the homography-regression target (the model has the head).
    pub fn new(cfg: &TrainConfig, multiple: usize, hom_target: bool) -> Result<Self> {
        cfg.validate()?;
        let multiple = multiple.max(1);
        if cfg.crop[0] < multiple || cfg.crop[1] < multiple {
            return Err(Error::invalid(
                "train.crop",
                format!("{:?}", cfg.crop),
                format!("must be at least the encoder's input multiple {multiple}"),
            ));
        }
        Ok(SampleBuilder {
            cfg: cfg.clone(),
            multiple,
            hom_target,
        })
    }

    /// The crop `(height, width)`: the configured crop floored to the input multiple. Every
    /// sample has this size, so that samples batch; an image smaller than the crop is padded
    /// with zeros that are marked invalid.
    pub fn crop_size(&self) -> (usize, usize) {
        let m = self.multiple;
        (self.cfg.crop[0] / m * m, self.cfg.crop[1] / m * m)
    }

    /// One sample; every random choice comes from `rng`.
    pub fn build(
        &self,
        pair: &ImagePair,
        labels: &PairLabels,
        rng: &mut ChaCha8Rng,
    ) -> Result<Sample> {
        check_labels(pair, labels)?;
        let upscaled = match self.cfg.upscale_to {
            0 => None,
            n => upscale_pair(pair, labels, n, self.cfg.upscale_mixed_axes)?,
        };
        let (pair, labels) = match &upscaled {
            Some((p, l)) => (p, l),
            None => (pair, labels),
        };
        let (iw, ih) = (pair.first.width(), pair.first.height());
        let (h, w) = self.crop_size();
        // Inclusive top-left range, as Python's `random.randint`.
        let y0 = rng.random_range(0..=ih.saturating_sub(h));
        let x0 = rng.random_range(0..=iw.saturating_sub(w));
        let inside = Mask::new(
            w,
            h,
            (0..w * h)
                .map(|i| u8::from(i % w + x0 < iw && i / w + y0 < ih))
                .collect(),
        )?;
        let crops = [
            crop(&pair.first, x0, y0, w, h)?,
            crop(&pair.second, x0, y0, w, h)?,
        ];
        let pts = [
            shift_points(&labels.first, x0, y0, w, h),
            shift_points(&labels.second, x0, y0, w, h),
        ];
        // single_image: both slots take one spectrum, chosen with probability ½; random_pairs:
        // each slot independently takes the other spectrum with probability ½.
        let mut src = [0usize, 1];
        if self.cfg.single_image {
            let one = usize::from(!rng.random_bool(0.5));
            src = [one, one];
        } else if self.cfg.random_pairs {
            if rng.random_bool(0.5) {
                src[0] = 1;
            }
            if rng.random_bool(0.5) {
                src[1] = 0;
            }
        }
        let mut images = src.map(|s| crops[s].clone());
        // The reference keeps slot 0's labels on slot 0 whatever image it holds (§9 item 19).
        let mut points = if self.cfg.labels_stay_in_slot && !self.cfg.single_image {
            pts.clone()
        } else {
            src.map(|s| pts[s].clone())
        };
        if let Some(photo) = &self.cfg.photometric {
            for img in images.iter_mut() {
                photometric(img, photo, rng)?;
            }
        }
        let mut homographies = [Homography::identity(), Homography::identity()];
        let mut valid = [inside.clone(), inside.clone()];
        if self.cfg.homographic {
            let slot = usize::from(!rng.random_bool(0.5));
            let hm = sample_homography(w, h, &self.cfg.homographies, rng)?;
            let border = if self.cfg.border_reflect {
                Border::Reflect101
            } else {
                Border::Constant(0.0)
            };
            images[slot] =
                warp_perspective(&images[slot], &hm, w, h, Interpolation::Bilinear, border)?;
            let warped = valid_mask(w, h, &hm, 2 * self.cfg.valid_border_margin, true)?;
            valid[slot] = if inside.count() == w * h {
                warped
            } else {
                and_warped(&warped, &inside, &hm)?
            };
            if !self.cfg.unwarped_labels {
                points[slot] = warp_labels(&hm, &points[slot], w, h);
            }
            homographies[slot] = hm;
        }
        let hom_target = if self.hom_target {
            Some(hom_target(
                &homographies,
                w,
                h,
                self.cfg.raw_homography_target,
            )?)
        } else {
            None
        };
        Ok(Sample {
            name: pair.name.clone(),
            images,
            keypoints: points.map(|p| keypoint_map(&p, w, h)),
            valid,
            homographies,
            is_first: src.map(|s| s == 0),
            hom_target,
        })
    }
}

/// The pair's images agree in size and its labels lie on them: labels that record a size
/// (ours) must have been made on this size, and every label (the reference's record none) must
/// be inside the image, so that labels of other images are an error rather than noise.
fn check_labels(pair: &ImagePair, labels: &PairLabels) -> Result<()> {
    let (iw, ih) = (pair.first.width(), pair.first.height());
    if (pair.second.width(), pair.second.height()) != (iw, ih) {
        return Err(Error::SizeMismatch {
            what: format!("pair {}: the two images differ in size", pair.name),
        });
    }
    if labels.width > 0 && (labels.width, labels.height) != (iw, ih) {
        return Err(Error::SizeMismatch {
            what: format!(
                "pair {}: the images are {iw}x{ih} but its labels were made on {}x{}",
                pair.name, labels.width, labels.height
            ),
        });
    }
    let outside = labels
        .first
        .iter()
        .chain(&labels.second)
        .find(|&&[x, y]| x as usize >= iw || y as usize >= ih);
    if let Some([x, y]) = outside {
        return Err(Error::SizeMismatch {
            what: format!(
                "pair {}: label (x {x}, y {y}) lies outside its {iw}x{ih} images \
                 (labels of other images?)",
                pair.name
            ),
        });
    }
    Ok(())
}

/// The `w × h` window at `(x0, y0)`, zero beyond the image.
fn crop(img: &Image, x0: usize, y0: usize, w: usize, h: usize) -> Result<Image> {
    let (iw, ih) = (img.width(), img.height());
    let src = img.to_gray();
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w + x0, i / w + y0);
            if x < iw && y < ih {
                src.data()[y * iw + x]
            } else {
                0.0
            }
        })
        .collect();
    Image::from_gray(w, h, data)
}

/// `warped` restricted to where the warp of `inside` (the real image area) is valid.
fn and_warped(warped: &Mask, inside: &Mask, h: &Homography) -> Result<Mask> {
    let (w, ht) = (inside.width(), inside.height());
    let img = Image::from_gray(w, ht, inside.data().iter().map(|&v| f32::from(v)).collect())?;
    let moved = warp_perspective(
        &img,
        h,
        w,
        ht,
        Interpolation::Nearest,
        Border::Constant(0.0),
    )?;
    let data = warped
        .data()
        .iter()
        .zip(moved.data())
        .map(|(&a, &b)| u8::from(a != 0 && b > 0.5))
        .collect();
    Mask::new(w, ht, data)
}

/// Label positions `[x, y]` of the full image, moved into the crop and filtered to it.
fn shift_points(p: &[[u32; 2]], x0: usize, y0: usize, w: usize, h: usize) -> Vec<(usize, usize)> {
    p.iter()
        .filter_map(|&[x, y]| {
            let (x, y) = (x as usize, y as usize);
            (x >= x0 && y >= y0 && x < x0 + w && y < y0 + h).then(|| (x - x0, y - y0))
        })
        .collect()
}

/// Labels moved by `h` to the nearest pixel, keeping those that land inside the image.
pub fn warp_labels(
    h: &Homography,
    p: &[(usize, usize)],
    w: usize,
    ht: usize,
) -> Vec<(usize, usize)> {
    p.iter()
        .filter_map(|&(x, y)| {
            let q = h.try_apply(Point::new(x as f64, y as f64))?;
            let (qx, qy) = ((q.x + 0.5).floor(), (q.y + 0.5).floor());
            let inside = (0.0..w as f64).contains(&qx) && (0.0..ht as f64).contains(&qy);
            inside.then_some((qx as usize, qy as usize))
        })
        .collect()
}

fn keypoint_map(p: &[(usize, usize)], w: usize, h: usize) -> Vec<f32> {
    let mut m = vec![0.0f32; w * h];
    for &(x, y) in p {
        m[y * w + x] = 1.0;
    }
    m
}

/// The homography-regression target (fidelity §5.4). Reference: the corners of the central 128²
/// square with the `(h/2, w/2)` origin read as `(x, y)`, moved by the warped slot's H without
/// perspective division and truncated. Correct (§9 item 3): corners of the central square
/// moved by `H_gt = H₂·H₁⁻¹` with division, displacements divided by the square's side.
pub(super) fn hom_target(
    hs: &[Homography; 2],
    w: usize,
    h: usize,
    reference: bool,
) -> Result<[f32; 8]> {
    let mut out = [0f32; 8];
    if reference {
        let (a, b) = (hs[0].to_rows(), hs[1].to_rows());
        let m: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum())
        });
        let (tx, ty) = ((h / 2) as f64 - 64.0, (w / 2) as f64 - 64.0);
        let corners = [
            (tx, ty),
            (tx + 128.0, ty),
            (tx + 128.0, ty + 128.0),
            (tx, ty + 128.0),
        ];
        for (i, &(x, y)) in corners.iter().enumerate() {
            let v: [f64; 3] = std::array::from_fn(|r| m[r][0] * x + m[r][1] * y + m[r][2]);
            out[2 * i] = (v[0].trunc() - x) as f32;
            out[2 * i + 1] = (v[1].trunc() - y) as f32;
        }
        return Ok(out);
    }
    let gt = hs[1].after(&hs[0].inverse())?;
    let s = 128.0f64.min(w as f64).min(h as f64);
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let half = s / 2.0;
    let corners = [(-half, -half), (half, -half), (half, half), (-half, half)];
    for (i, &(dx, dy)) in corners.iter().enumerate() {
        let p = Point::new(cx + dx, cy + dy);
        let q = gt.apply(p);
        out[2 * i] = ((q.x - p.x) / s) as f32;
        out[2 * i + 1] = ((q.y - p.y) / s) as f32;
    }
    Ok(out)
}

/// One slot of a batch as tensors.
#[derive(Clone, Debug)]
pub struct SlotBatch {
    /// Images `B×1×H×W`.
    pub images: Tensor,
    /// Keypoint maps `B×H×W`.
    pub keypoints: Tensor,
    /// Valid masks `B×H×W` (1 valid, 0 not).
    pub valid: Tensor,
    /// Homographies `B×3×3`.
    pub homographies: Tensor,
    /// Each image's spectrum (with `random_pairs` or `single_image`, not always the slot's).
    pub spectra: Vec<Spectrum>,
}

/// A batch of samples as tensors (f32, CPU).
#[derive(Clone, Debug)]
pub struct Batch {
    /// The first slot.
    pub first: SlotBatch,
    /// The second slot.
    pub second: SlotBatch,
    /// Homography-regression targets `B×8`, when the samples have them.
    pub hom_target: Option<Tensor>,
}

/// Stacks samples of one crop size into tensors.
pub fn collate(samples: &[Sample]) -> Result<Batch> {
    let Some(s0) = samples.first() else {
        return Err(Error::msg("cannot batch zero samples"));
    };
    let (w, h) = (s0.images[0].width(), s0.images[0].height());
    if samples
        .iter()
        .any(|s| s.images.iter().any(|i| (i.width(), i.height()) != (w, h)))
    {
        return Err(Error::SizeMismatch {
            what: "batch: samples of different crop sizes".into(),
        });
    }
    let b = samples.len();
    let dev = Device::Cpu;
    let slot = |k: usize| -> Result<SlotBatch> {
        let imgs: Vec<f32> = samples
            .iter()
            .flat_map(|s| s.images[k].data().iter().copied())
            .collect();
        let kp: Vec<f32> = samples
            .iter()
            .flat_map(|s| s.keypoints[k].iter().copied())
            .collect();
        let valid: Vec<f32> = samples
            .iter()
            .flat_map(|s| s.valid[k].data().iter().map(|&v| f32::from(v)))
            .collect();
        let hs: Vec<f32> = samples
            .iter()
            .flat_map(|s| s.homographies[k].to_rows().concat())
            .map(|v| v as f32)
            .collect();
        Ok(SlotBatch {
            images: Tensor::from_vec(imgs, (b, 1, h, w), &dev)?,
            keypoints: Tensor::from_vec(kp, (b, h, w), &dev)?,
            valid: Tensor::from_vec(valid, (b, h, w), &dev)?,
            homographies: Tensor::from_vec(hs, (b, 3, 3), &dev)?,
            spectra: samples
                .iter()
                .map(|s| Spectrum::of_slot(usize::from(!s.is_first[k])))
                .collect(),
        })
    };
    let hom_target = match samples
        .iter()
        .map(|s| s.hom_target)
        .collect::<Option<Vec<_>>>()
    {
        Some(t) => Some(Tensor::from_vec(t.concat(), (b, 8), &dev)?),
        None => None,
    };
    Ok(Batch {
        first: slot(0)?,
        second: slot(1)?,
        hom_target,
    })
}
