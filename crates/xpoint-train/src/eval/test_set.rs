//! Persisted test sets (fidelity §7.6): per pair a crop, the slot that is warped and the
//! homography, drawn once from a seed and stored as JSON, so that every model is measured on
//! the same warps.

use std::collections::BTreeSet;
use std::path::Path;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Homography, Image, Result};
use xpoint_geometry::warp::{valid_mask, warp_perspective, Border, Interpolation, Mask};
use xpoint_geometry::{sample_homography, HomographyParams};

use crate::data::PairDataset;
use crate::train::upscale::{resize_bilinear, upscaled_size};

/// The `format` tag of a test-set file.
pub const TEST_SET_FORMAT: &str = "xpoint-test-set";
/// The current file version.
pub const TEST_SET_VERSION: u32 = 1;

/// The homography parameters of the test protocol (fidelity §7.6): scaling 0.1, perspective
/// 0.05/0.05, patch ratio 0.9, max angle 1.57, translation overflow 0.05, artifacts allowed.
pub fn test_homography_params() -> HomographyParams {
    HomographyParams {
        scaling_amplitude: 0.1,
        perspective_amplitude_x: 0.05,
        perspective_amplitude_y: 0.05,
        patch_ratio: 0.9,
        max_angle: 1.57,
        allow_artifacts: true,
        translation_overflow: 0.05,
        ..HomographyParams::default()
    }
}

/// Which image of a pair is warped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Slot {
    /// The first modality's image.
    First,
    /// The second modality's image.
    Second,
}

/// A crop rectangle in pixels of the full image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crop {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

/// One test pair: everything needed to rebuild it from the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestPair {
    /// The dataset member name.
    pub name: String,
    /// The crop taken from both images.
    pub crop: Crop,
    /// The slot warped by `h`; the other slot is the identity.
    pub warped: Slot,
    /// The warp of the cropped image, row-major 3×3 (crop pixels → warped pixels).
    #[serde(rename = "H")]
    pub h: [[f64; 3]; 3],
}

/// A test set: the dataset it was drawn from and its pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestSet {
    /// Always [`TEST_SET_FORMAT`].
    pub format: String,
    /// [`TEST_SET_VERSION`].
    pub version: u32,
    /// The dataset path as given when the set was made.
    pub dataset: String,
    /// The dataset's first and second modality names.
    pub modalities: [String; 2],
    /// The seed the set was drawn with (for the record; the pairs define the set).
    pub seed: u64,
    /// Valid-mask margin: the warped slot's mask is eroded by twice this, image border included.
    pub valid_border_margin: usize,
    /// The sampler parameters the homographies were drawn with (for the record).
    pub homography: HomographyParams,
    /// Pairs with a side under this are upscaled (bilinear, both sides reaching it) before
    /// the crop, as the reference's dataset does for ReDFeat images (fidelity §6.1); 0: off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub upscale_to: usize,
    /// The pairs, in evaluation order.
    pub pairs: Vec<TestPair>,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// How [`TestSet::generate`] draws a set; the defaults are the test protocol's.
#[derive(Clone, Debug, PartialEq)]
pub struct TestSetOptions {
    /// Number of pairs (a random subset, kept in dataset order); `None` takes every pair.
    pub count: Option<usize>,
    /// Crop `(width, height)`.
    pub crop: (usize, usize),
    /// Homography sampler parameters.
    pub homography: HomographyParams,
    /// Valid-mask margin (erosion by twice this).
    pub valid_border_margin: usize,
    /// Seed of the one random stream everything is drawn from.
    pub seed: u64,
    /// Leave out pairs smaller than the crop instead of failing.
    pub skip_small: bool,
    /// Upscale pairs with a side under this before cropping (0: off); see [`TestSet::upscale_to`].
    pub upscale_to: usize,
}

impl Default for TestSetOptions {
    fn default() -> Self {
        TestSetOptions {
            count: None,
            crop: (256, 256),
            homography: test_homography_params(),
            valid_border_margin: 4,
            seed: 0,
            skip_small: false,
            upscale_to: 0,
        }
    }
}

/// A test pair rebuilt from the dataset: both cropped images (one warped), the ground truth
/// and the valid masks.
#[derive(Clone, Debug, PartialEq)]
pub struct MaterialisedPair {
    /// The member name.
    pub name: String,
    /// The first image (crop, warped when it is the warped slot).
    pub first: Image,
    /// The second image.
    pub second: Image,
    /// Ground truth first → second: `H_second · H_first⁻¹`.
    pub h_gt: Homography,
    /// The slot homographies `[H_first, H_second]` (one is the identity).
    pub slots: [Homography; 2],
    /// Valid masks `[first, second]`; the unwarped slot's is all valid.
    pub masks: [Mask; 2],
}

impl TestSet {
    /// Draws a test set from `dataset` (recorded as `dataset_path`). One ChaCha8 stream
    /// seeded by `opts.seed` draws, in order: the order in which pairs are considered (for a
    /// subset), then per chosen pair, in dataset order, the crop origin, the warped slot and
    /// the homography; so the set depends only on the seed and the dataset. A pair smaller
    /// than the crop is an error naming it, unless `skip_small` leaves it out.
    pub fn generate(
        dataset: &dyn PairDataset,
        dataset_path: &str,
        opts: &TestSetOptions,
    ) -> Result<TestSet> {
        let (cw, ch) = opts.crop;
        if cw == 0 || ch == 0 {
            return Err(Error::invalid(
                "crop",
                format!("{cw}x{ch}"),
                "must be non-empty",
            ));
        }
        opts.homography.validate()?;
        let names = dataset.names();
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let want = opts.count.unwrap_or(names.len());
        if want > names.len() {
            return Err(Error::invalid(
                "count",
                want,
                format!("{dataset_path} holds only {} pairs", names.len()),
            ));
        }
        // Candidates in a seeded random order (dataset order when taking every pair).
        let mut order: Vec<usize> = (0..names.len()).collect();
        if opts.count.is_some() {
            order.shuffle(&mut rng);
        }
        let mut chosen = Vec::with_capacity(want);
        for i in order {
            if chosen.len() == want {
                break;
            }
            let name = &names[i];
            let pair = dataset.load(name)?;
            let (w, h) = (pair.first.width(), pair.first.height());
            let (w, h) = upscaled_size(w, h, opts.upscale_to).unwrap_or((w, h));
            if w >= cw && h >= ch {
                chosen.push((i, w, h));
            } else if !opts.skip_small {
                return Err(Error::SizeMismatch {
                    what: format!(
                        "pair {name} of {dataset_path} is {w}x{h}, smaller than the {cw}x{ch} crop"
                    ),
                });
            }
        }
        // Without a count, `skip_small` takes every pair that fits.
        let short = opts.count.is_some() && chosen.len() < want;
        if short || chosen.is_empty() {
            return Err(Error::msg(format!(
                "{dataset_path}: only {} pairs fit the {cw}x{ch} crop, {want} wanted",
                chosen.len()
            )));
        }
        chosen.sort_unstable();
        let mut pairs = Vec::with_capacity(chosen.len());
        for (i, w, h) in chosen {
            let x = rng.random_range(0..=w - cw);
            let y = rng.random_range(0..=h - ch);
            let warped = if rng.random_bool(0.5) {
                Slot::First
            } else {
                Slot::Second
            };
            let hom = sample_homography(cw, ch, &opts.homography, &mut rng)?;
            pairs.push(TestPair {
                name: names[i].clone(),
                crop: Crop {
                    x,
                    y,
                    width: cw,
                    height: ch,
                },
                warped,
                h: hom.to_rows(),
            });
        }
        Ok(TestSet {
            format: TEST_SET_FORMAT.into(),
            version: TEST_SET_VERSION,
            dataset: dataset_path.into(),
            modalities: dataset.modalities(),
            seed: opts.seed,
            valid_border_margin: opts.valid_border_margin,
            homography: opts.homography.clone(),
            upscale_to: opts.upscale_to,
            pairs,
        })
    }

    /// Writes the set as JSON, atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        xpoint_core::io::write_json_atomic(path, self)
    }

    /// Reads and checks a test-set file; errors name the file and what is wrong.
    pub fn load(path: impl AsRef<Path>) -> Result<TestSet> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let set: TestSet = serde_json::from_str(&text)
            .map_err(|e| Error::msg(format!("{}: not a valid test set: {e}", path.display())))?;
        set.validate()
            .map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
        Ok(set)
    }

    /// Checks the format tag, version, crops, homographies and that names are unique.
    pub fn validate(&self) -> Result<()> {
        if self.format != TEST_SET_FORMAT {
            return Err(Error::invalid(
                "format",
                &self.format,
                format!("expected `{TEST_SET_FORMAT}`"),
            ));
        }
        if self.version != TEST_SET_VERSION {
            return Err(Error::invalid(
                "version",
                self.version,
                format!("this build reads version {TEST_SET_VERSION}"),
            ));
        }
        if self.pairs.is_empty() {
            return Err(Error::msg("the test set has no pairs"));
        }
        let mut seen = BTreeSet::new();
        for p in &self.pairs {
            if !seen.insert(p.name.as_str()) {
                return Err(Error::msg(format!("pair {} appears twice", p.name)));
            }
            if p.crop.width == 0 || p.crop.height == 0 {
                return Err(Error::msg(format!("pair {}: empty crop", p.name)));
            }
            p.homography()?;
        }
        Ok(())
    }

    /// Rebuilds pair `index` from `dataset`.
    pub fn materialise(&self, index: usize, dataset: &dyn PairDataset) -> Result<MaterialisedPair> {
        let pair = self.pairs.get(index).ok_or_else(|| {
            Error::invalid(
                "pair index",
                index,
                format!("the set has {} pairs", self.pairs.len()),
            )
        })?;
        pair.materialise(dataset, self.valid_border_margin, self.upscale_to)
    }
}

impl TestPair {
    /// The stored warp as a checked homography.
    pub fn homography(&self) -> Result<Homography> {
        Homography::from_rows(self.h).map_err(|e| Error::msg(format!("pair {}: H: {e}", self.name)))
    }

    /// Loads the pair (upscaled when a side is under `upscale_to`, 0 = never), crops both
    /// images, warps the chosen slot (bilinear, reflect-101 border, as the reference's
    /// augmentation) and computes its valid mask (erosion by `2 · margin`, image border
    /// included).
    pub fn materialise(
        &self,
        dataset: &dyn PairDataset,
        margin: usize,
        upscale_to: usize,
    ) -> Result<MaterialisedPair> {
        let h = self.homography()?;
        let mut pair = dataset.load(&self.name)?;
        let (w0, h0) = (pair.first.width(), pair.first.height());
        if let Some((nw, nh)) = upscaled_size(w0, h0, upscale_to) {
            pair.first = resize_bilinear(&pair.first, nw, nh)?;
            pair.second = resize_bilinear(&pair.second, nw, nh)?;
        }
        let Crop {
            width: w,
            height: hgt,
            ..
        } = self.crop;
        let first = crop(&pair.first, &self.crop, &self.name)?;
        let second = crop(&pair.second, &self.crop, &self.name)?;
        let warp = |img: &Image| {
            warp_perspective(img, &h, w, hgt, Interpolation::Bilinear, Border::Reflect101)
        };
        // Saturating: the margin comes from the file.
        let warped_mask = valid_mask(w, hgt, &h, margin.saturating_mul(2), true)?;
        let full = Mask::filled(w, hgt, true)?;
        let id = Homography::identity();
        Ok(match self.warped {
            Slot::First => MaterialisedPair {
                name: self.name.clone(),
                first: warp(&first)?,
                second,
                h_gt: h.inverse(),
                slots: [h, id],
                masks: [warped_mask, full],
            },
            Slot::Second => MaterialisedPair {
                name: self.name.clone(),
                first,
                second: warp(&second)?,
                h_gt: h,
                slots: [id, h],
                masks: [full, warped_mask],
            },
        })
    }
}

/// The `c` rectangle of `img`; errors when it does not fit (the dataset changed).
fn crop(img: &Image, c: &Crop, name: &str) -> Result<Image> {
    let (w, h, ch) = (img.width(), img.height(), img.channels());
    // Saturating: a crop from the file may overflow; it then does not fit either.
    if c.x.saturating_add(c.width) > w || c.y.saturating_add(c.height) > h {
        return Err(Error::SizeMismatch {
            what: format!(
                "pair {name}: crop {}x{} at ({}, {}) does not fit the {w}x{h} image (has the dataset changed?)",
                c.width, c.height, c.x, c.y
            ),
        });
    }
    let mut data = Vec::with_capacity(c.width * c.height * ch);
    for y in c.y..c.y + c.height {
        let row = (y * w + c.x) * ch;
        data.extend_from_slice(&img.data()[row..row + c.width * ch]);
    }
    Image::new(c.width, c.height, ch, data)
}
