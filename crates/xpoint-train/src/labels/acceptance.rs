//! The three keypoint-acceptance rules of the ablation (fidelity §2.3 step 6–7, §2.4), each a
//! registered [`Acceptance`] component:
//!
//! * `gaussian_product`: MultiPoint's `prod` aggregation of Gaussian-smoothed maps; one label
//!   set shared by both spectra; finished with `sqrt(acc / count)`.
//! * `window`: the binary windowing of the earlier work (a detection survives a view when the
//!   other spectrum detects within the window; survivors become 1).
//! * `proposed_window`: XPoint's probabilistic windowing (the same products, kept as weights).

use serde::{Deserialize, Serialize};
use xpoint_core::registry::{AcceptanceConfig, BuildContext};
use xpoint_core::traits::{Acceptance, CombineFrame, Combined, ProbMap};
use xpoint_core::{Error, Result};

use super::prob::{gaussian_smooth, window_sum, SmoothingPadding};

fn check_same_size(a: &ProbMap, b: &ProbMap) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) || a.data.len() != b.data.len() {
        return Err(Error::SizeMismatch {
            what: format!(
                "acceptance maps {}x{} and {}x{}",
                a.width, a.height, b.width, b.height
            ),
        });
    }
    Ok(())
}

fn check_odd(key: &str, v: usize, allow_zero: bool) -> Result<()> {
    if (allow_zero && v == 0) || v % 2 == 1 {
        Ok(())
    } else {
        let what = if allow_zero {
            "odd, or 0 for none"
        } else {
            "odd"
        };
        Err(Error::invalid(key, v, format!("must be {what}")))
    }
}

/// `acc / count`, 0 where nothing was counted.
fn divide(acc: &ProbMap, count: &ProbMap, sqrt: bool) -> Result<ProbMap> {
    check_same_size(acc, count)?;
    let data = acc
        .data
        .iter()
        .zip(&count.data)
        .map(|(&a, &c)| {
            let v = if c > 0.0 { a / c } else { 0.0 };
            if sqrt {
                v.max(0.0).sqrt()
            } else {
                v
            }
        })
        .collect();
    Ok(ProbMap {
        width: acc.width,
        height: acc.height,
        data,
    })
}

/// Config of [`GaussianProduct`] (`type: gaussian_product`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaussianProductConfig {
    /// Side of the Gaussian applied to each spectrum's map before the product (odd; 0 = no
    /// smoothing, MultiPoint's plain product). The reference does not record which size the
    /// paper's "Gaussian" row used; 3 is `model_weights/surf`'s `smoothing_kernel_size`.
    pub kernel_size: usize,
    /// `reflect` (the adaptation-level `filter_size`) or `zeros` (the detector-level
    /// `prob_smoothing`).
    pub padding: SmoothingPadding,
}

impl Default for GaussianProductConfig {
    fn default() -> Self {
        GaussianProductConfig {
            kernel_size: 3,
            padding: SmoothingPadding::Reflect,
        }
    }
}

xpoint_core::component! {
    name: "gaussian_product",
    summary: "product of Gaussian-smoothed maps in the warped frame (MultiPoint), one shared label set",
    example: "type: gaussian_product\nkernel_size: 3\npadding: reflect\n",
    impl AcceptanceConfig for GaussianProductConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            check_odd("kernel_size", self.kernel_size, true)
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Acceptance>> {
            self.validate(ctx)?;
            Ok(Box::new(GaussianProduct { cfg: self.clone() }))
        }
    }
}

/// MultiPoint's product rule (see [`GaussianProductConfig`]).
#[derive(Debug)]
pub struct GaussianProduct {
    cfg: GaussianProductConfig,
}

impl Acceptance for GaussianProduct {
    fn frame(&self) -> CombineFrame {
        CombineFrame::Warped
    }

    fn combine(&self, first: &ProbMap, second: &ProbMap) -> Result<Combined> {
        check_same_size(first, second)?;
        let (k, pad) = (self.cfg.kernel_size, self.cfg.padding);
        let (a, b) = (
            gaussian_smooth(first, k, pad),
            gaussian_smooth(second, k, pad),
        );
        let data = a.data.iter().zip(&b.data).map(|(x, y)| x * y).collect();
        Ok(Combined::Shared(ProbMap {
            width: a.width,
            height: a.height,
            data,
        }))
    }

    fn finish(&self, accumulated: Combined, count: &ProbMap) -> Result<Combined> {
        match accumulated {
            Combined::Shared(acc) => Ok(Combined::Shared(divide(&acc, count, true)?)),
            Combined::PerSpectrum(..) => Err(Error::msg(
                "gaussian_product accumulates one shared map, got two",
            )),
        }
    }
}

/// Config of the binary [`Window`] rule (`type: window`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowConfig {
    /// Side of the search window in pixels (odd; 5: a partner within ±2 px).
    pub window_size: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig { window_size: 5 }
    }
}

/// Config of the probabilistic [`Window`] rule (`type: proposed_window`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProposedWindowConfig {
    /// Side of the search window in pixels (odd; 5: a partner within ±2 px).
    pub window_size: usize,
}

impl Default for ProposedWindowConfig {
    fn default() -> Self {
        ProposedWindowConfig { window_size: 5 }
    }
}

/// The window rule of `size` (checked odd), binary or weighted; validation runs again here
/// because `build` may be called without it.
fn window(size: usize, weighted: bool) -> Result<Box<dyn Acceptance>> {
    check_odd("window_size", size, false)?;
    Ok(Box::new(Window { size, weighted }))
}

xpoint_core::component! {
    name: "window",
    summary: "binary windowing: a detection counts when the other spectrum detects within the window",
    example: "type: window\nwindow_size: 5\n",
    impl AcceptanceConfig for WindowConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            check_odd("window_size", self.window_size, false)
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Acceptance>> {
            window(self.window_size, false)
        }
    }
}

xpoint_core::component! {
    name: "proposed_window",
    summary: "XPoint's probabilistic windowing: detections weighted by the other spectrum's support",
    example: "type: proposed_window\nwindow_size: 5\n",
    impl AcceptanceConfig for ProposedWindowConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            check_odd("window_size", self.window_size, false)
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Acceptance>> {
            window(self.window_size, true)
        }
    }
}

/// The window rules (`search_window`, fidelity §2.4): `out_A = A · S_B`, `out_B = B · S_A` with
/// `S` the window sum; binary (`weighted = false`) turns every positive value into 1.
#[derive(Debug)]
pub struct Window {
    size: usize,
    weighted: bool,
}

impl Window {
    /// A window rule of side `size` (odd), binary or weighted.
    pub fn new(size: usize, weighted: bool) -> Result<Self> {
        check_odd("window_size", size, false)?;
        Ok(Window { size, weighted })
    }

    fn gate(&self, own: &ProbMap, support: &ProbMap) -> ProbMap {
        let data = own
            .data
            .iter()
            .zip(&support.data)
            .map(|(&a, &s)| {
                let v = a * s;
                if !self.weighted && v > 0.0 {
                    1.0
                } else {
                    v
                }
            })
            .collect();
        ProbMap {
            width: own.width,
            height: own.height,
            data,
        }
    }
}

impl Acceptance for Window {
    fn frame(&self) -> CombineFrame {
        CombineFrame::Original
    }

    fn combine(&self, first: &ProbMap, second: &ProbMap) -> Result<Combined> {
        check_same_size(first, second)?;
        let (s1, s2) = (window_sum(first, self.size), window_sum(second, self.size));
        Ok(Combined::PerSpectrum(
            self.gate(first, &s2),
            self.gate(second, &s1),
        ))
    }

    fn finish(&self, accumulated: Combined, count: &ProbMap) -> Result<Combined> {
        match accumulated {
            Combined::PerSpectrum(a, b) => Ok(Combined::PerSpectrum(
                divide(&a, count, false)?,
                divide(&b, count, false)?,
            )),
            Combined::Shared(_) => Err(Error::msg("window rules accumulate two maps, got one")),
        }
    }
}
