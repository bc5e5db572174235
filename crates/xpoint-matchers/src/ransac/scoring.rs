//! Residuals and the MAGSAC++ quality function (Barath, Noskova, Ivashechkin & Matas,
//! "MAGSAC++, a fast, reliable and accurate robust estimator", CVPR 2020).
//!
//! # The σ-consensus++ formulas
//!
//! An inlier's residual `r` under noise `σ` per coordinate in `ν` dimensions has the χ density
//! `g(r | σ) = 2·C(ν)·σ^{−ν}·r^{ν−1}·exp(−r²/2σ²)`, `C(ν) = 1 / (2^{ν/2}·Γ(ν/2))`, and counts as
//! an inlier below `τ(σ) = k·σ`, `k` the 0.99 quantile of χ_ν. With σ uniform on `[0, σ_max]`,
//! marginalising `g` over σ gives the IRLS weight (substituting `t = r²/2σ²`):
//!
//! `w(r) = C(ν)·2^{(ν−1)/2} / σ_max · [Γ(a, r²/2σ_max²) − Γ(a, k²/2)]`, `a = (ν−1)/2`,
//!
//! (upper incomplete Γ) for `r < k·σ_max`, else 0. The loss is `ρ(r) = ∫₀^r x·w(x) dx`
//! (so that `w = ρ′/r`, as IRLS needs); integrating `Γ(a, u)` by parts, with `U = r²/2σ_max²`,
//!
//! `ρ(r) = C(ν)·2^{(ν−1)/2}·σ_max · [γ(a + 1, U) + U·(Γ(a, U) − Γ(a, k²/2))]`
//!
//! (lower incomplete γ), constant `ρ(kσ_max) = C(ν)·2^{(ν−1)/2}·σ_max·γ(a + 1, k²/2)` beyond the
//! threshold. A model's quality is `Σ ρ(rᵢ)`, lower is better.
//!
//! Both are tabulated once per threshold: `ρ` against `r²` (smooth there, and scoring then needs
//! no square root) and `w` against `r` (it has a square-root cusp in `r²` at 0).

use xpoint_core::{Homography, Point};

/// Degrees of freedom `ν` of the residual model. The forward transfer error is a 2-D vector,
/// but MAGSAC++ models a homography correspondence as a point in ℝ⁴ (`k = 3.64`); on the
/// fixtures ν = 4 is both more accurate and closer to OpenCV than ν = 2.
pub const RESIDUAL_DOF: u32 = 4;

/// Table resolution; linear interpolation between entries.
const TABLE_SIZE: usize = 2048;

/// The squared forward transfer error `‖H(src) − dst‖²`; infinite on the horizon line.
#[inline]
pub fn residual_sq(h: &[f64; 9], s: Point, d: Point) -> f64 {
    let w = h[6] * s.x + h[7] * s.y + h[8];
    if w == 0.0 {
        return f64::INFINITY;
    }
    let iw = 1.0 / w;
    let u = (h[0] * s.x + h[1] * s.y + h[2]) * iw - d.x;
    let v = (h[3] * s.x + h[4] * s.y + h[5]) * iw - d.y;
    u * u + v * v
}

/// The row-major entries of `h`, for [`residual_sq`].
pub fn entries(h: &Homography) -> [f64; 9] {
    let r = h.to_rows();
    [
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    ]
}

/// Writes every squared residual into `out`.
pub fn residuals_sq(h: &Homography, src: &[Point], dst: &[Point], out: &mut Vec<f64>) {
    let e = entries(h);
    out.clear();
    out.extend(src.iter().zip(dst).map(|(s, d)| residual_sq(&e, *s, *d)));
}

/// The tabulated MAGSAC++ loss and weight for one `σ_max`.
#[derive(Clone, Debug)]
pub struct MagsacLoss {
    /// The squared cut-off `(k·σ_max)²` beyond which a residual is an outlier.
    threshold_sq: f64,
    /// Table steps: `TABLE_SIZE / cut-off²` and `TABLE_SIZE / cut-off`.
    loss_scale: f64,
    weight_scale: f64,
    loss: Vec<f64>,
    weight: Vec<f64>,
    outlier_loss: f64,
}

impl MagsacLoss {
    /// Tables for noise levels up to `sigma_max` (px) and `dof` degrees of freedom (≥ 2); the
    /// loss saturates at residual `k·σ_max`.
    pub fn new(sigma_max: f64, dof: u32) -> Self {
        let nu = f64::from(dof.max(2));
        let a = 0.5 * (nu - 1.0);
        let k = chi_quantile(nu, 0.99);
        let threshold = k * sigma_max;
        let c = 1.0 / (2f64.powf(0.5 * nu) * gamma_half_integer(0.5 * nu));
        let factor = c * 2f64.powf(a);
        let kk = 0.5 * k * k;
        let upper_k = upper_gamma(a, kk);
        let rho = |u: f64| {
            factor * sigma_max * (lower_gamma(a + 1.0, u) + u * (upper_gamma(a, u) - upper_k))
        };
        let wgt = |u: f64| (factor / sigma_max * (upper_gamma(a, u) - upper_k)).max(0.0);
        let t2 = threshold * threshold;
        let to_u = |r2: f64| r2 / (2.0 * sigma_max * sigma_max);
        let loss = (0..=TABLE_SIZE)
            .map(|i| rho(to_u(t2 * i as f64 / TABLE_SIZE as f64)))
            .collect();
        let weight = (0..=TABLE_SIZE)
            .map(|i| {
                let r = threshold * i as f64 / TABLE_SIZE as f64;
                wgt(to_u(r * r))
            })
            .collect();
        MagsacLoss {
            threshold_sq: t2,
            loss_scale: TABLE_SIZE as f64 / t2,
            weight_scale: TABLE_SIZE as f64 / threshold,
            loss,
            weight,
            outlier_loss: rho(kk),
        }
    }

    /// The residual `k·σ_max` (px) at and beyond which the loss saturates.
    pub fn cutoff(&self) -> f64 {
        self.threshold_sq.sqrt()
    }

    /// The loss of an outlier (any residual at or beyond the cut-off).
    pub fn outlier_loss(&self) -> f64 {
        self.outlier_loss
    }

    /// `ρ` at squared residual `r2`.
    #[inline]
    pub fn loss(&self, r2: f64) -> f64 {
        if r2.is_nan() || r2 >= self.threshold_sq {
            return self.outlier_loss;
        }
        lerp(&self.loss, r2 * self.loss_scale)
    }

    /// The IRLS weight `w` at squared residual `r2` (0 at and beyond the cut-off).
    #[inline]
    pub fn weight(&self, r2: f64) -> f64 {
        if r2.is_nan() || r2 >= self.threshold_sq {
            return 0.0;
        }
        lerp(&self.weight, r2.sqrt() * self.weight_scale)
    }

    /// The model quality `Σ ρ(rᵢ)`, abandoned (returning `None`) as soon as the partial sum
    /// reaches `bound`: every term is non-negative, so the model cannot win any more.
    pub fn score(&self, h: &Homography, src: &[Point], dst: &[Point], bound: f64) -> Option<f64> {
        let e = entries(h);
        let mut total = 0.0;
        for (chunk_s, chunk_d) in src.chunks(64).zip(dst.chunks(64)) {
            for (s, d) in chunk_s.iter().zip(chunk_d) {
                total += self.loss(residual_sq(&e, *s, *d));
            }
            if total >= bound {
                return None;
            }
        }
        Some(total)
    }
}

#[inline]
fn lerp(table: &[f64], x: f64) -> f64 {
    let i = (x as usize).min(table.len() - 2);
    let f = x - i as f64;
    table[i] + f * (table[i + 1] - table[i])
}

/// `Γ(a)` for `a` a positive multiple of ½ (all that `ν ∈ ℕ` needs).
fn gamma_half_integer(a: f64) -> f64 {
    let (mut g, mut x) = if (a.fract() - 0.5).abs() < 1e-9 {
        (std::f64::consts::PI.sqrt(), 0.5)
    } else {
        (1.0, 1.0)
    };
    while x + 0.5 < a {
        g *= x;
        x += 1.0;
    }
    g
}

/// Lower incomplete gamma `γ(a, x)` by its power series, which converges for every `x`; it is
/// only evaluated for `x ≤ k²/2` (under 10 for the DOF used), so a few dozen terms suffice.
fn lower_gamma(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let mut term = 1.0 / a;
    let mut sum = term;
    for n in 1..1000 {
        term *= x / (a + n as f64);
        sum += term;
        if term < 1e-17 * sum {
            break;
        }
    }
    sum * x.powf(a) * (-x).exp()
}

/// Upper incomplete gamma `Γ(a, x) = Γ(a) − γ(a, x)`.
fn upper_gamma(a: f64, x: f64) -> f64 {
    gamma_half_integer(a) - lower_gamma(a, x)
}

/// The `p` quantile of the χ distribution with `nu` degrees of freedom, by bisection on the
/// regularised lower incomplete gamma `P(ν/2, k²/2) = p`.
fn chi_quantile(nu: f64, p: f64) -> f64 {
    let a = 0.5 * nu;
    let g = gamma_half_integer(a);
    let (mut lo, mut hi) = (0.0f64, 20.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if lower_gamma(a, 0.5 * mid * mid) / g < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn special_functions() {
        // χ₂: P = 1 − exp(−k²/2) ⇒ k = √(−2 ln 0.01).
        assert!((chi_quantile(2.0, 0.99) - (-2.0 * 0.01f64.ln()).sqrt()).abs() < 1e-9);
        // χ₄ 0.99 quantile: √13.2767.
        assert!((chi_quantile(4.0, 0.99) - 13.276_704f64.sqrt()).abs() < 1e-5);
        assert!((gamma_half_integer(2.5) - 0.75 * std::f64::consts::PI.sqrt()).abs() < 1e-12);
        // γ(1, x) = 1 − e^{−x}; Γ(½, x) = √π·erfc(√x), erfc(1) = 0.157299207.
        assert!((lower_gamma(1.0, 2.0) - (1.0 - (-2.0f64).exp())).abs() < 1e-14);
        let erfc1 = 0.157_299_207_050_285_13;
        assert!((upper_gamma(0.5, 1.0) - std::f64::consts::PI.sqrt() * erfc1).abs() < 1e-12);
    }

    #[test]
    fn loss_is_monotone_and_weight_is_its_derivative() {
        let m = MagsacLoss::new(2.0 / chi_quantile(4.0, 0.99), RESIDUAL_DOF);
        assert!((m.cutoff() - 2.0).abs() < 1e-12);
        let mut prev = -1.0;
        for i in 0..=400 {
            let r = 2.2 * i as f64 / 400.0;
            let l = m.loss(r * r);
            assert!(l >= prev - 1e-12);
            prev = l;
        }
        assert_eq!(m.loss(4.0), m.outlier_loss());
        assert_eq!(m.weight(4.0), 0.0);
        assert!(m.weight(0.0) > m.weight(1.0) && m.weight(1.0) > m.weight(1.9));
        // ρ′(r) = r·w(r), checked by central differences.
        for r in [0.3, 0.8, 1.2, 1.7] {
            let h = 1e-4;
            let d = (m.loss((r + h) * (r + h)) - m.loss((r - h) * (r - h))) / (2.0 * h);
            assert!(
                (d - r * m.weight(r * r)).abs() < 2e-3 * m.weight(0.0),
                "r={r}"
            );
        }
    }
}
