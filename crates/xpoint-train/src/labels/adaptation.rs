//! Multispectral homographic adaptation (fidelity §2.3): the base detector is run on the aligned
//! pair and on `num_homographies − 1` random warps of it; each view's detections are brought
//! back, combined across spectra by the acceptance rule, masked, accumulated and normalised by
//! the per-pixel view count; then `min_count`, NMS and the detection threshold give the labels.

use crate::config::LabelsConfig;
use rand::Rng;
use rayon::prelude::*;
use xpoint_core::registry::BuildContext;
use xpoint_core::traits::{Acceptance, CombineFrame, Combined, ProbMap};
use xpoint_core::{Detector, Error, Homography, Image, Result, Spectrum};
use xpoint_geometry::warp::{
    valid_mask, warp_perspective, warp_perspective_reference_compat, Border, Interpolation, Padding,
};
use xpoint_geometry::{sample_homography, HomographyParams};

use super::labelset::PairLabels;
use super::nms::box_nms;
use super::prob::{detections_to_prob_map, image_to_map, map_to_image};

/// The reference's NMS overlap threshold.
const NMS_IOU: f32 = 0.1;

/// The numeric settings of the adaptation (everything in [`LabelsConfig`] but the components).
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptationSettings {
    /// Views, the identity included (≥ 1).
    pub num_homographies: usize,
    /// Sampler parameters of the random views.
    pub homographies: HomographyParams,
    /// Erosion of each view's valid mask.
    pub erosion_radius: usize,
    /// Erode from the image boundary too.
    pub mask_border: bool,
    /// Minimum per-pixel view count; below it the output is 0.
    pub min_count: usize,
    /// Final threshold and NMS candidate threshold.
    pub detection_threshold: f32,
    /// NMS box side; 0 disables NMS.
    pub nms_size: usize,
    /// Labels kept per image after NMS; 0 keeps all.
    pub top_k: usize,
    /// Use the reference's kornia warper (fidelity §1.4) instead of the exact warp.
    pub reference_compat: bool,
    /// Aggregate the detector's probability map, where it has one, instead of its
    /// thresholded detections (the reference's export with a model).
    pub soft_maps: bool,
}

impl AdaptationSettings {
    /// The settings of a `labels` config section.
    pub fn from_config(cfg: &LabelsConfig) -> Self {
        AdaptationSettings {
            num_homographies: cfg.num_homographies,
            homographies: cfg.homographies.clone(),
            erosion_radius: cfg.erosion_radius,
            mask_border: cfg.mask_border,
            min_count: cfg.min_count,
            detection_threshold: cfg.detection_threshold as f32,
            nms_size: cfg.nms_size,
            top_k: cfg.top_k,
            reference_compat: cfg.reference_compat,
            soft_maps: cfg.soft_maps,
        }
    }
}

/// Accumulates views for one acceptance rule: `acc += combine(view) · valid`, `count += valid`.
#[derive(Debug)]
pub struct Accumulator<'a> {
    rule: &'a dyn Acceptance,
    acc: Option<Combined>,
    count: ProbMap,
}

impl<'a> Accumulator<'a> {
    /// An empty accumulator for `width × height` maps.
    pub fn new(rule: &'a dyn Acceptance, width: usize, height: usize) -> Self {
        Accumulator {
            rule,
            acc: None,
            count: ProbMap::zeros(width, height),
        }
    }

    /// The identity view: combined as is, valid everywhere (no mask, as the reference).
    pub fn add_identity(&mut self, first: &ProbMap, second: &ProbMap) -> Result<()> {
        let ones = ProbMap {
            width: self.count.width,
            height: self.count.height,
            data: vec![1.0; self.count.data.len()],
        };
        let combined = self.rule.combine(first, second)?;
        self.add(combined, &ones)
    }

    /// A warped view: `first`/`second` are the detections in the warped frame, `valid` the
    /// view's valid mask already brought back, `unwarp` brings a map back (bilinear, zeros).
    pub fn add_view(
        &mut self,
        first: &ProbMap,
        second: &ProbMap,
        valid: &ProbMap,
        unwarp: impl Fn(&ProbMap) -> Result<ProbMap>,
    ) -> Result<()> {
        let combined = combine_view(self.rule, first, second, unwarp)?;
        self.add(combined, valid)
    }

    /// Adds an already combined view (in the original frame) with its valid mask.
    pub fn add(&mut self, combined: Combined, valid: &ProbMap) -> Result<()> {
        same_size(&self.count, valid)?;
        let masked = match combined {
            Combined::Shared(m) => Combined::Shared(times(&m, valid)?),
            Combined::PerSpectrum(a, b) => {
                Combined::PerSpectrum(times(&a, valid)?, times(&b, valid)?)
            }
        };
        self.acc = Some(match (self.acc.take(), masked) {
            (None, m) => m,
            (Some(Combined::Shared(mut a)), Combined::Shared(m)) => {
                add_into(&mut a, &m);
                Combined::Shared(a)
            }
            (Some(Combined::PerSpectrum(mut a, mut b)), Combined::PerSpectrum(m, n)) => {
                add_into(&mut a, &m);
                add_into(&mut b, &n);
                Combined::PerSpectrum(a, b)
            }
            _ => {
                return Err(Error::msg(
                    "acceptance rule changed between shared and per-spectrum maps",
                ))
            }
        });
        add_into(&mut self.count, valid);
        Ok(())
    }

    /// The rule's final maps, zeroed where fewer than `min_count` views were valid, and the
    /// per-pixel view count.
    pub fn finish(self, min_count: usize) -> Result<(Combined, ProbMap)> {
        let acc = self
            .acc
            .ok_or_else(|| Error::msg("no view was accumulated"))?;
        let out = self.rule.finish(acc, &self.count)?;
        let floor = min_count as f32;
        let cut = |mut m: ProbMap| {
            for (v, c) in m.data.iter_mut().zip(&self.count.data) {
                if *c < floor {
                    *v = 0.0;
                }
            }
            m
        };
        let out = match out {
            Combined::Shared(m) => Combined::Shared(cut(m)),
            Combined::PerSpectrum(a, b) => Combined::PerSpectrum(cut(a), cut(b)),
        };
        Ok((out, self.count))
    }
}

fn combine_view(
    rule: &dyn Acceptance,
    first: &ProbMap,
    second: &ProbMap,
    unwarp: impl Fn(&ProbMap) -> Result<ProbMap>,
) -> Result<Combined> {
    Ok(match rule.frame() {
        CombineFrame::Warped => match rule.combine(first, second)? {
            Combined::Shared(m) => Combined::Shared(unwarp(&m)?),
            Combined::PerSpectrum(a, b) => Combined::PerSpectrum(unwarp(&a)?, unwarp(&b)?),
        },
        CombineFrame::Original => rule.combine(&unwarp(first)?, &unwarp(second)?)?,
    })
}

fn same_size(a: &ProbMap, b: &ProbMap) -> Result<()> {
    if a.data.len() != b.data.len() || a.width != b.width {
        return Err(Error::SizeMismatch {
            what: format!("maps {}x{} and {}x{}", a.width, a.height, b.width, b.height),
        });
    }
    Ok(())
}

fn times(a: &ProbMap, b: &ProbMap) -> Result<ProbMap> {
    same_size(a, b)?;
    let data = a.data.iter().zip(&b.data).map(|(x, y)| x * y).collect();
    Ok(ProbMap {
        width: a.width,
        height: a.height,
        data,
    })
}

fn add_into(a: &mut ProbMap, b: &ProbMap) {
    for (x, y) in a.data.iter_mut().zip(&b.data) {
        *x += y;
    }
}

/// The adaptation engine: a base detector, an acceptance rule and the settings.
#[derive(Debug)]
pub struct HomographicAdaptation {
    detector: Box<dyn Detector>,
    /// The detector bound to each spectrum (first optical, second thermal), for one that
    /// treats them apart (a multispectral network, whose export routes each image to its
    /// spectrum's encoder as the reference's does).
    per_spectrum: Option<[Box<dyn Detector>; 2]>,
    rule: Box<dyn Acceptance>,
    settings: AdaptationSettings,
}

impl HomographicAdaptation {
    /// Checks the settings and assembles the engine.
    pub fn new(
        detector: Box<dyn Detector>,
        rule: Box<dyn Acceptance>,
        settings: AdaptationSettings,
    ) -> Result<Self> {
        if settings.num_homographies == 0 {
            return Err(Error::invalid(
                "num_homographies",
                0,
                "at least 1 (the identity view)",
            ));
        }
        if !(settings.detection_threshold.is_finite() && settings.detection_threshold >= 0.0) {
            return Err(Error::invalid(
                "detection_threshold",
                settings.detection_threshold,
                "must be finite and non-negative",
            ));
        }
        settings.homographies.validate()?;
        let per_spectrum = match (
            detector.for_spectrum(Spectrum::Optical),
            detector.for_spectrum(Spectrum::Thermal),
        ) {
            (Some(optical), Some(thermal)) => Some([optical, thermal]),
            _ => None,
        };
        Ok(HomographicAdaptation {
            detector,
            per_spectrum,
            rule,
            settings,
        })
    }

    /// Builds the detector and rule of a `labels` config section.
    pub fn from_config(cfg: &LabelsConfig, ctx: &BuildContext) -> Result<Self> {
        let detector = cfg.detector.checked_build(ctx)?;
        let rule = cfg.acceptance.checked_build(ctx)?;
        Self::new(detector, rule, AdaptationSettings::from_config(cfg))
    }

    /// The settings.
    pub fn settings(&self) -> &AdaptationSettings {
        &self.settings
    }

    /// The final per-pixel maps (after `min_count`, before NMS) and the view count of a pair.
    ///
    /// The random homographies are drawn from `rng` in view order before any view runs, so
    /// the result depends on the stream only, not on how views are scheduled.
    pub fn aggregate<R: Rng + ?Sized>(
        &self,
        first: &Image,
        second: &Image,
        rng: &mut R,
    ) -> Result<(Combined, ProbMap)> {
        let (w, h) = (first.width(), first.height());
        if (second.width(), second.height()) != (w, h) {
            return Err(Error::SizeMismatch {
                what: format!(
                    "pair images {w}x{h} and {}x{}",
                    second.width(),
                    second.height()
                ),
            });
        }
        let homographies = (1..self.settings.num_homographies)
            .map(|_| sample_homography(w, h, &self.settings.homographies, rng))
            .collect::<Result<Vec<_>>>()?;
        // Every view has this size: build the detector's size-dependent state once, up front.
        for slot in 0..2 {
            self.detector(slot).prepare(w, h)?;
        }
        let (p1, p2) = rayon::join(|| self.detect(0, first), || self.detect(1, second));
        let mut acc = Accumulator::new(self.rule.as_ref(), w, h);
        acc.add_identity(&p1?, &p2?)?;
        // Views run a chunk at a time, so that a pair holds at most one chunk of finished view
        // maps rather than all of them, and are summed in view order, so that the
        // floating-point result is schedule independent.
        for chunk in homographies.chunks(views_in_flight()) {
            let views: Vec<Result<(Combined, ProbMap)>> = chunk
                .par_iter()
                .map(|hom| self.view(first, second, hom))
                .collect();
            for view in views {
                let (combined, valid) = view?;
                acc.add(combined, &valid)?;
            }
        }
        acc.finish(self.settings.min_count)
    }

    /// The labels of a pair: NMS and threshold on the aggregated maps.
    pub fn label<R: Rng + ?Sized>(
        &self,
        name: &str,
        first: &Image,
        second: &Image,
        rng: &mut R,
    ) -> Result<PairLabels> {
        let (maps, _) = self.aggregate(first, second, rng)?;
        let s = &self.settings;
        let points = |m: &ProbMap| {
            let mut p: Vec<[u32; 2]> =
                box_nms(m, s.nms_size, s.detection_threshold, NMS_IOU, s.top_k)
                    .into_iter()
                    .map(|k| [k.x as u32, k.y as u32])
                    .collect();
            p.sort_by_key(|&[x, y]| (y, x));
            p
        };
        let (shared, a, b) = match &maps {
            Combined::Shared(m) => {
                let p = points(m);
                (true, p.clone(), p)
            }
            Combined::PerSpectrum(m, n) => (false, points(m), points(n)),
        };
        Ok(PairLabels {
            name: name.to_string(),
            width: first.width(),
            height: first.height(),
            shared,
            first: a,
            second: b,
        })
    }

    /// The detector of a pair's slot (0 optical, 1 thermal).
    fn detector(&self, slot: usize) -> &dyn Detector {
        match &self.per_spectrum {
            Some(d) => d[slot].as_ref(),
            None => self.detector.as_ref(),
        }
    }

    /// The map of `image`, in slot `slot` of its pair.
    fn detect(&self, slot: usize, image: &Image) -> Result<ProbMap> {
        let detector = self.detector(slot);
        if self.settings.soft_maps {
            if let Some(map) = detector.probability_map(image)? {
                return Ok(map);
            }
        }
        if let Some(map) = detector.detection_map(image)? {
            return Ok(map);
        }
        // Positions are all a view needs: the detector may skip its description.
        let keypoints = detector.keypoints(image)?;
        Ok(detections_to_prob_map(
            &keypoints,
            image.width(),
            image.height(),
        ))
    }

    /// One random view, combined and brought back, with its valid mask brought back.
    fn view(&self, first: &Image, second: &Image, hom: &Homography) -> Result<(Combined, ProbMap)> {
        let (w, h) = (first.width(), first.height());
        let s = &self.settings;
        let mask = valid_mask(w, h, hom, s.erosion_radius, s.mask_border)?;
        let mask = ProbMap {
            width: w,
            height: h,
            data: mask.data().iter().map(|&v| f32::from(v)).collect(),
        };
        let back = hom.inverse();
        let (q1, q2) = rayon::join(
            || self.detect(0, &self.warp_image(first, hom)?),
            || self.detect(1, &self.warp_image(second, hom)?),
        );
        let valid = self.unwarp(&mask, &back, Interpolation::Nearest)?;
        let combined = combine_view(self.rule.as_ref(), &q1?, &q2?, |m| {
            self.unwarp(m, &back, Interpolation::Bilinear)
        })?;
        Ok((combined, valid))
    }

    fn warp_image(&self, img: &Image, hom: &Homography) -> Result<Image> {
        let (w, h) = (img.width(), img.height());
        if self.settings.reference_compat {
            warp_perspective_reference_compat(
                img,
                hom,
                w,
                h,
                Interpolation::Bilinear,
                Padding::Reflection,
            )
        } else {
            warp_perspective(img, hom, w, h, Interpolation::Bilinear, Border::Reflect)
        }
    }

    fn unwarp(&self, map: &ProbMap, back: &Homography, mode: Interpolation) -> Result<ProbMap> {
        let img = map_to_image(map)?;
        let (w, h) = (map.width, map.height);
        let out = if self.settings.reference_compat {
            warp_perspective_reference_compat(&img, back, w, h, mode, Padding::Zeros)?
        } else {
            warp_perspective(&img, back, w, h, mode, Border::Constant(0.0))?
        };
        image_to_map(&out)
    }
}

/// Views of one pair computed at once: one per worker thread of the current pool.
fn views_in_flight() -> usize {
    rayon::current_num_threads().max(1)
}

#[cfg(test)]
mod tests;
