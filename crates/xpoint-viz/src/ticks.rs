//! "Nice" axis ranges and tick positions (steps of 1, 2 or 5 times a power of ten).

/// A tick step near `span / target` rounded to 1, 2 or 5 × 10^k.
pub fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let f = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    f * mag
}

/// Widens `[lo, hi]` outwards to whole tick steps; a zero-width range is opened around its value.
pub fn nice_range(lo: f64, hi: f64, target: usize) -> (f64, f64) {
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - pad, hi + pad)
    };
    let step = nice_step(hi - lo, target);
    ((lo / step).floor() * step, (hi / step).ceil() * step)
}

/// Tick values inside `[lo, hi]` at multiples of `step`.
pub fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick label with as many decimals as the step needs (`0.25` steps get two).
pub fn label(value: f64, step: f64) -> String {
    let decimals = (-step.log10() - 1e-9).ceil().clamp(0.0, 6.0) as usize;
    let decimals = if (step * 10f64.powi(decimals as i32)).fract().abs() > 1e-6 {
        (decimals + 1).min(6)
    } else {
        decimals
    };
    let s = format!("{value:.decimals$}");
    // "-0.00" reads as a bug on an axis.
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_values() {
        // span 10 / 5 = 2 → step 2; span 1 / 5 = 0.2 → 0.2; span 0.9 / 5 = 0.18 → 0.2.
        assert_eq!(nice_step(10.0, 5), 2.0);
        assert!((nice_step(1.0, 5) - 0.2).abs() < 1e-12);
        assert!((nice_step(0.9, 5) - 0.2).abs() < 1e-12);
        assert_eq!(nice_range(1.0, 10.0, 5), (0.0, 10.0));
        // A single value 3 opens to [2.7, 3.3] (±10 %), widened to 0.2 steps: [2.6, 3.4].
        let (lo, hi) = nice_range(3.0, 3.0, 5);
        assert!(
            (lo - 2.6).abs() < 1e-9 && (hi - 3.4).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(ticks(0.0, 10.0, 2.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(label(0.4, 0.2), "0.4");
        assert_eq!(label(0.25, 0.05), "0.25");
        assert_eq!(label(-0.0, 0.1), "0.0");
        assert_eq!(label(10.0, 2.0), "10");
        assert_eq!(label(3.0, 1.0), "3");
    }
}
