//! The encoders of the XPoint network (XPoint, arXiv 2411.07430, fidelity §4.1): one shared by
//! both spectra (`model.multispectral: false`, the shipped experiment), or one per spectrum
//! built from the same encoder config with parameters of their own (`true`, the reference
//! module's default). The spec does not name the per-spectrum encoders' state-dict entries;
//! they follow the reference's MultiPoint ancestor, `encoder_optical.*` and `encoder_thermal.*`,
//! beside the shared `encoder.*`. The heads are shared in both cases.
//!
//! Routing as the reference's: a batch that mixes spectra is split by spectrum, each part runs
//! through its encoder on its own (its own batch-norm statistics), and the features are put
//! back in the batch's order, so the heads see the whole batch at once.
//!
//! Shapes: images `B×C×H×W` with one [`Spectrum`] per image → features `B×F×H/s×W/s`, in the
//! images' order.

use candle_core::Tensor;
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result, Spectrum};
use xpoint_nn::traits::Encoder;
use xpoint_nn::{Mode, NetContext, ParamStore};

use crate::ModelConfig;

/// State-dict prefix of the shared encoder (every encoder builds under it).
pub const SHARED_PREFIX: &str = "encoder";
/// State-dict prefix of a multispectral model's optical encoder.
pub const OPTICAL_PREFIX: &str = "encoder_optical";
/// State-dict prefix of a multispectral model's thermal encoder.
pub const THERMAL_PREFIX: &str = "encoder_thermal";

// The encoders' sub-passes of a model's pass (see `Mode::derive`); the shared and the optical
// encoder keep the single-encoder model's stream.
const STREAM_ENCODER: u64 = 3;
const STREAM_ENCODER_THERMAL: u64 = 7;

// Seed offsets of the per-spectrum encoders' initialisation, so that the two start apart.
const SEED_OPTICAL: u64 = 0x6f70_7469_6361_6c00;
const SEED_THERMAL: u64 = 0x7468_6572_6d61_6c00;

/// One shared encoder, or one per spectrum.
#[derive(Debug)]
pub(crate) enum Encoders {
    Shared(Box<dyn Encoder>),
    PerSpectrum {
        optical: Box<dyn Encoder>,
        thermal: Box<dyn Encoder>,
    },
}

impl Encoders {
    /// Builds the encoder(s) of `cfg` into `store` (the store `ctx` builds into).
    pub(crate) fn build(cfg: &ModelConfig, ctx: &BuildContext, store: &ParamStore) -> Result<Self> {
        let build = |ctx: &BuildContext| cfg.encoder.checked_build(ctx);
        if !cfg.multispectral {
            return Ok(Encoders::Shared(build(ctx)?));
        }
        // Each copy builds into a store of its own under the usual name, pretrained or
        // component weights included, and then moves under its spectrum's name.
        let copy = |prefix: &str, offset: u64| -> Result<Box<dyn Encoder>> {
            let own = ParamStore::new(ctx.seed.wrapping_add(offset));
            let mut c = ctx.clone();
            c.set_params(own.clone());
            let encoder = build(&c)?;
            store.adopt(&own, SHARED_PREFIX, prefix)?;
            Ok(encoder)
        };
        let optical = copy(OPTICAL_PREFIX, SEED_OPTICAL)?;
        let thermal = copy(THERMAL_PREFIX, SEED_THERMAL)?;
        Ok(Encoders::PerSpectrum { optical, thermal })
    }

    /// The shared encoder, or the optical one (both are built from one config, so their
    /// sizes agree).
    pub(crate) fn first(&self) -> &dyn Encoder {
        match self {
            Encoders::Shared(e) => e.as_ref(),
            Encoders::PerSpectrum { optical, .. } => optical.as_ref(),
        }
    }

    /// The encoder that images of `spectrum` go through.
    pub(crate) fn get(&self, spectrum: Spectrum) -> &dyn Encoder {
        match (self, spectrum) {
            (Encoders::Shared(e), _) => e.as_ref(),
            (Encoders::PerSpectrum { optical, .. }, Spectrum::Optical) => optical.as_ref(),
            (Encoders::PerSpectrum { thermal, .. }, Spectrum::Thermal) => thermal.as_ref(),
        }
    }

    /// The state-dict prefixes of the encoder variables.
    pub(crate) fn prefixes(&self) -> &'static [&'static str] {
        match self {
            Encoders::Shared(_) => &[SHARED_PREFIX],
            Encoders::PerSpectrum { .. } => &[OPTICAL_PREFIX, THERMAL_PREFIX],
        }
    }

    /// Features of `images`, image `i` through the encoder of `spectra[i]`.
    pub(crate) fn forward(
        &self,
        images: &Tensor,
        spectra: &[Spectrum],
        mode: Mode,
    ) -> Result<Tensor> {
        let b = images.dim(0)?;
        if spectra.len() != b {
            return Err(Error::SizeMismatch {
                what: format!(
                    "model input: {b} image(s) but {} spectrum flag(s)",
                    spectra.len()
                ),
            });
        }
        let run = |spectrum: Spectrum, x: &Tensor| {
            let stream = match (self, spectrum) {
                (Encoders::PerSpectrum { .. }, Spectrum::Thermal) => STREAM_ENCODER_THERMAL,
                _ => STREAM_ENCODER,
            };
            self.get(spectrum).forward_t(x, mode.derive(stream))
        };
        if matches!(self, Encoders::Shared(_)) {
            return run(Spectrum::Optical, images);
        }
        let pick = |s: Spectrum| -> Vec<u32> {
            (0..b as u32)
                .filter(|&i| spectra[i as usize] == s)
                .collect()
        };
        let (optical, thermal) = (pick(Spectrum::Optical), pick(Spectrum::Thermal));
        if thermal.is_empty() {
            return run(Spectrum::Optical, images);
        }
        if optical.is_empty() {
            return run(Spectrum::Thermal, images);
        }
        let dev = images.device();
        let part = |ids: &[u32]| images.index_select(&Tensor::new(ids, dev)?, 0);
        let fo = run(Spectrum::Optical, &part(&optical)?)?;
        let ft = run(Spectrum::Thermal, &part(&thermal)?)?;
        // Row k of [optical; thermal] is image optical/thermal[k]: invert to the batch order.
        let mut order = vec![0u32; b];
        for (k, &i) in optical.iter().chain(&thermal).enumerate() {
            order[i as usize] = k as u32;
        }
        Ok(Tensor::cat(&[&fo, &ft], 0)?.index_select(&Tensor::new(order.as_slice(), dev)?, 0)?)
    }
}
