//! The learned pipeline's detector (XPoint, arXiv 2411.07430, fidelity §7.1–§7.2): the network in
//! eval mode on one grey image, keypoints from its probability map, descriptors sampled from
//! its dense map. It is a [`Detector`] like the classical ones, so matching, outlier
//! rejection, `register` and evaluation need nothing else.
//!
//! A multispectral model's detector runs one image through the encoder of the spectrum it is
//! bound to (optical unless bound otherwise by [`Detector::for_spectrum`]), so that a pair's
//! [`Detector::detect_pair`] sends the first image through the optical encoder and the second
//! through the thermal one.
//!
//! Shapes: image `H×W` → padded input `1×C×H'×W'` (`H'`, `W'` the next multiples of the
//! encoder's input multiple, reflection padded at the bottom and right) → probabilities
//! `H'×W'` cut back to `H×W` → keypoints `N` and descriptors `N×D`.

use std::path::Path;
use std::sync::Arc;

use candle_core::{Device, Tensor};

use super::{extract_keypoints, sample_descriptors, ExtractConfig, ModelConfig, XPointModel};
use xpoint_core::registry::BuildContext;
use xpoint_core::traits::{Detector, ProbMap};
use xpoint_core::{Descriptors, Error, Features, Image, Result, Spectrum};
use xpoint_nn::{reflection_pad2d, Mode};

/// Keypoints and descriptors from the network (see the module docs).
#[derive(Debug, Clone)]
pub struct LearnedDetector {
    model: Arc<XPointModel>,
    extract: ExtractConfig,
    /// The encoder images go through in a multispectral model.
    spectrum: Spectrum,
}

impl LearnedDetector {
    /// Wraps a model (with its weights loaded) and the extraction settings; images are taken
    /// as optical.
    pub fn new(model: Arc<XPointModel>, extract: ExtractConfig) -> Self {
        LearnedDetector {
            model,
            extract,
            spectrum: Spectrum::Optical,
        }
    }

    /// This detector taking its images as `spectrum` (which matters only to a multispectral
    /// model).
    pub fn with_spectrum(mut self, spectrum: Spectrum) -> Self {
        self.spectrum = spectrum;
        self
    }

    /// The spectrum this detector takes its images as.
    pub fn spectrum(&self) -> Spectrum {
        self.spectrum
    }

    /// Builds the network of `model`, loads `weights` into it, and extracts keypoints with
    /// `extract`.
    pub fn load(
        model: &ModelConfig,
        weights: &Path,
        extract: ExtractConfig,
        ctx: &BuildContext,
    ) -> Result<Self> {
        let net = XPointModel::build(model, ctx)?;
        net.load_weights(weights)?;
        Ok(LearnedDetector::new(Arc::new(net), extract))
    }

    /// The network.
    pub fn model(&self) -> &XPointModel {
        &self.model
    }

    /// Probabilities `H'×W'` and descriptors `D×H'/s×W'/s` of one image, with the padded size.
    fn infer(&self, image: &Image) -> Result<(Tensor, Tensor, usize, usize)> {
        let (w, h) = (image.width(), image.height());
        let m = self.model.encoder().input_multiple().max(1);
        let (hp, wp) = (h.div_ceil(m) * m, w.div_ceil(m) * m);
        // The heads reflection-pad the coarse map, which needs two cells per side.
        let min = (2 * self.model.encoder().stride()).max(m);
        if h < min || w < min {
            return Err(Error::SizeMismatch {
                what: format!(
                    "image {w}x{h} is too small for the network (it needs at least {min}x{min})"
                ),
            });
        }
        let gray = image.to_gray();
        let x = Tensor::from_slice(gray.data(), (1, 1, h, w), &Device::Cpu)?;
        let x = if (hp, wp) != (h, w) {
            reflection_pad2d(&x, [0, wp - w, 0, hp - h])?
        } else {
            x
        };
        let out = self.model.forward_as(&x, &[self.spectrum], Mode::Eval)?;
        let prob = self.model.probabilities(&out.logits)?.squeeze(0)?;
        Ok((prob, out.descriptors.squeeze(0)?, hp, wp))
    }
}

fn check_finite(image: &Image) -> Result<()> {
    if image.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFinite(
            "image given to the learned detector".into(),
        ))
    }
}

impl Detector for LearnedDetector {
    fn for_spectrum(&self, spectrum: Spectrum) -> Option<Box<dyn Detector>> {
        self.model
            .is_multispectral()
            .then(|| Box::new(self.clone().with_spectrum(spectrum)) as Box<dyn Detector>)
    }

    fn probability_map(&self, image: &Image) -> Result<Option<ProbMap>> {
        check_finite(image)?;
        let (w, h) = (image.width(), image.height());
        let (prob, _, _, _) = self.infer(image)?;
        let prob = prob.narrow(0, 0, h)?.narrow(1, 0, w)?;
        Ok(Some(ProbMap {
            width: w,
            height: h,
            data: prob.flatten_all()?.to_vec1::<f32>()?,
        }))
    }

    fn detect(&self, image: &Image) -> Result<Features> {
        check_finite(image)?;
        let (w, h) = (image.width(), image.height());
        let (prob, desc, hp, wp) = self.infer(image)?;
        let prob = prob.narrow(0, 0, h)?.narrow(1, 0, w)?;
        self.features(&prob, &desc, hp, wp)
    }

    fn detect_from_maps(
        &self,
        image: &Image,
        derive: &dyn Fn(&ProbMap) -> Vec<ProbMap>,
    ) -> Result<Option<Vec<Features>>> {
        check_finite(image)?;
        let (w, h) = (image.width(), image.height());
        let (prob, desc, hp, wp) = self.infer(image)?;
        let prob = prob.narrow(0, 0, h)?.narrow(1, 0, w)?;
        let map = ProbMap {
            width: w,
            height: h,
            data: prob.flatten_all()?.to_vec1::<f32>()?,
        };
        derive(&map)
            .into_iter()
            .map(|m| {
                if (m.width, m.height) != (w, h) || m.data.len() != w * h {
                    return Err(Error::SizeMismatch {
                        what: format!(
                            "derived probability map {}x{} for a {w}x{h} image",
                            m.width, m.height
                        ),
                    });
                }
                let p = Tensor::from_vec(m.data, (h, w), prob.device())?;
                self.features(&p, &desc, hp, wp)
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }
}

impl LearnedDetector {
    /// Keypoints of `prob` (`H×W`) by this detector's extraction, with their descriptors from
    /// `desc` of the padded `hp × wp` input.
    fn features(&self, prob: &Tensor, desc: &Tensor, hp: usize, wp: usize) -> Result<Features> {
        let keypoints = extract_keypoints(prob, &self.extract)?;
        let d = sample_descriptors(desc, &keypoints, hp, wp)?;
        let dim = d.dim(1)?;
        let data = d.flatten_all()?.to_vec1::<f32>()?;
        Features::new(keypoints, Some(Descriptors::new(dim, data)?))
    }
}
