//! The random homography sampler of the reference (fidelity §1.1) and its corner variant (§1.2).
//!
//! Every draw is uniform, as in the shipped code (not the truncated normal of the paper). The
//! random stream cannot match NumPy's, so only the distribution is reproduced.

use rand::seq::{IndexedRandom, SliceRandom};
use rand::Rng;

use crate::{perspective_transform, CornerHomographyParams, HomographyParams};
use crate::{Error, Homography, Point, Result};

/// Samples a random homography for a `width × height` image (fidelity §1.1, or §1.2 when
/// `params.corner_homography` is set).
///
/// The result maps the full image (corners at `0` and `W`/`H`) onto a shrunken, perturbed,
/// scaled, translated and rotated patch, so a warped image is a zoom-out. The transforms are
/// applied in a uniformly shuffled order.
///
/// With `allow_artifacts: false` every step keeps the patch inside the unit square. Where the
/// reference would crash because no scale or angle candidate keeps it inside (possible only with
/// `patch_ratio` near 1), this function skips that step instead (the identity for that step).
///
/// The 4-point solve is done in f64 (the reference rounds the corners to f32 first).
///
/// Errors on invalid parameters (see [`HomographyParams::validate`]), an empty image, an image
/// too small for the corner variant, or a patch that degenerates to a line.
///
/// ```
/// use rand::SeedableRng;
/// use xpoint_geometry::{sample_homography, HomographyParams};
///
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
/// let params = HomographyParams { allow_artifacts: false, ..HomographyParams::default() };
/// let h = sample_homography(256, 256, &params, &mut rng)?;
/// let c = h.apply(xpoint_core::Point::new(256.0, 256.0));
/// assert!((0.0..=256.0).contains(&c.x) && (0.0..=256.0).contains(&c.y));
/// # Ok::<(), xpoint_core::Error>(())
/// ```
pub fn sample_homography<R: Rng + ?Sized>(
    width: usize,
    height: usize,
    params: &HomographyParams,
    rng: &mut R,
) -> Result<Homography> {
    params.validate()?;
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            "image size",
            format!("{width}x{height}"),
            "must be non-empty",
        ));
    }
    if let Some(corner) = &params.corner_homography {
        return sample_corner_homography(width, height, corner, rng);
    }
    let patch = sample_patch(params, rng, &mut Vec::new());
    let (w, h) = (width as f64, height as f64);
    let scale = |p: &Point| Point::new(p.x * w, p.y * h);
    let src = UNIT_SQUARE.map(|p| scale(&p));
    let dst = patch.map(|p| scale(&p));
    perspective_transform(&src, &dst)
}

/// Unit-square corners in the reference's order: TL, BL, BR, TR.
const UNIT_SQUARE: [Point; 4] = [
    Point::new(0.0, 0.0),
    Point::new(0.0, 1.0),
    Point::new(1.0, 1.0),
    Point::new(1.0, 0.0),
];

/// One applied step with the value drawn for it; recorded so tests can check the ranges.
// Only the tests read the recorded values.
#[cfg_attr(not(test), allow(dead_code))]
#[derive(Clone, Copy, Debug, PartialEq)]
enum Step {
    Perspective {
        dy: f64,
        left: f64,
        right: f64,
    },
    Scale(f64),
    /// The shift and the patch's bounding box `[min x, min y, max x, max y]` after it.
    Translation(f64, f64, [f64; 4]),
    Rotation(f64),
    /// No candidate kept the patch inside (only without artifacts).
    Skipped,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Perspective,
    Scale,
    Translation,
    Rotation,
}

/// The normalised patch corners (TL, BL, BR, TR) that the unit square is mapped onto.
fn sample_patch<R: Rng + ?Sized>(
    p: &HomographyParams,
    rng: &mut R,
    trace: &mut Vec<Step>,
) -> [Point; 4] {
    let margin = (1.0 - p.patch_ratio) / 2.0;
    let mut pts =
        UNIT_SQUARE.map(|q| Point::new(margin + p.patch_ratio * q.x, margin + p.patch_ratio * q.y));
    let mut order: Vec<Kind> = [
        (p.perspective, Kind::Perspective),
        (p.scaling, Kind::Scale),
        (p.translation, Kind::Translation),
        (p.rotation, Kind::Rotation),
    ]
    .into_iter()
    .filter_map(|(on, k)| on.then_some(k))
    .collect();
    order.shuffle(rng);
    for kind in order {
        let step = match kind {
            Kind::Perspective => perspective(&mut pts, p, rng),
            Kind::Scale => scale(&mut pts, p, rng),
            Kind::Translation => translation(&mut pts, p, rng),
            Kind::Rotation => rotation(&mut pts, p, rng),
        };
        trace.push(step);
    }
    pts
}

/// `U(lo, hi)` as NumPy draws it; unlike `random_range` it accepts an empty range (`lo == hi`).
fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn perspective<R: Rng + ?Sized>(pts: &mut [Point; 4], p: &HomographyParams, rng: &mut R) -> Step {
    let (mut y_amp, mut left, mut right) = (
        (-p.perspective_amplitude_y, p.perspective_amplitude_y),
        (-p.perspective_amplitude_x, p.perspective_amplitude_x),
        (-p.perspective_amplitude_x, p.perspective_amplitude_x),
    );
    if !p.allow_artifacts {
        // The four points get +dy or -dy, so one symmetric range must keep all of them inside.
        let a = pts
            .iter()
            .map(|q| q.y.min(1.0 - q.y))
            .fold(p.perspective_amplitude_y, f64::min)
            .max(0.0);
        y_amp = (-a, a);
        left = clip_x(left, pts[0].x, pts[1].x);
        right = clip_x(right, pts[2].x, pts[3].x);
    }
    let dy = uniform(rng, y_amp.0, y_amp.1);
    let dl = uniform(rng, left.0, left.1);
    let dr = uniform(rng, right.0, right.1);
    let d = [(dl, dy), (dl, -dy), (dr, dy), (dr, -dy)];
    for (q, (dx, dy)) in pts.iter_mut().zip(d) {
        q.x += dx;
        q.y += dy;
    }
    Step::Perspective {
        dy,
        left: dl,
        right: dr,
    }
}

/// Narrows `(lo, hi)` so that both x coordinates stay in `[0, 1]`; empty ranges collapse to 0.
fn clip_x((lo, hi): (f64, f64), a: f64, b: f64) -> (f64, f64) {
    let lo = lo.max(-a.min(b));
    let hi = hi.min(1.0 - a.max(b));
    if lo <= hi {
        (lo, hi)
    } else {
        (0.0, 0.0)
    }
}

fn centroid(pts: &[Point; 4]) -> Point {
    let sx: f64 = pts.iter().map(|q| q.x).sum();
    let sy: f64 = pts.iter().map(|q| q.y).sum();
    Point::new(sx / 4.0, sy / 4.0)
}

/// True when every coordinate lies in `[0, 1)`, the reference's validity test.
fn inside(pts: &[Point; 4]) -> bool {
    pts.iter()
        .all(|q| (0.0..1.0).contains(&q.x) && (0.0..1.0).contains(&q.y))
}

fn scale<R: Rng + ?Sized>(pts: &mut [Point; 4], p: &HomographyParams, rng: &mut R) -> Step {
    let c = centroid(pts);
    let a = p.scaling_amplitude;
    let cands: Vec<(f64, [Point; 4])> = (0..p.n_scales)
        .map(|_| {
            let s = uniform(rng, 1.0 - a, 1.0 + a);
            let moved = pts.map(|q| Point::new((q.x - c.x) * s + c.x, (q.y - c.y) * s + c.y));
            (s, moved)
        })
        .collect();
    pick(pts, cands, p.allow_artifacts, rng).map_or(Step::Skipped, Step::Scale)
}

fn translation<R: Rng + ?Sized>(pts: &mut [Point; 4], p: &HomographyParams, rng: &mut R) -> Step {
    let (min_x, max_x) = min_max(pts.iter().map(|q| q.x));
    let (min_y, max_y) = min_max(pts.iter().map(|q| q.y));
    let extra = if p.allow_artifacts {
        p.translation_overflow
    } else {
        0.0
    };
    // A patch wider than the allowed span gives a reversed range; `uniform` then still draws
    // between the two bounds, which is the least surprising choice.
    let tx = uniform(rng, -min_x - extra, 1.0 - max_x + extra);
    let ty = uniform(rng, -min_y - extra, 1.0 - max_y + extra);
    for q in pts.iter_mut() {
        q.x += tx;
        q.y += ty;
    }
    Step::Translation(tx, ty, [min_x + tx, min_y + ty, max_x + tx, max_y + ty])
}

fn min_max(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    })
}

fn rotation<R: Rng + ?Sized>(pts: &mut [Point; 4], p: &HomographyParams, rng: &mut R) -> Step {
    let c = centroid(pts);
    let mut angles: Vec<f64> = (0..p.n_angles)
        .map(|_| uniform(rng, -p.max_angle, p.max_angle))
        .collect();
    // With artifacts the reference excludes this appended zero angle from the choice.
    if !p.allow_artifacts {
        angles.push(0.0);
    }
    let cands = angles
        .into_iter()
        .map(|t| {
            let (s, co) = t.sin_cos();
            // Row vector times [[cos, -sin], [sin, cos]], as the reference multiplies.
            let moved = pts.map(|q| {
                let (dx, dy) = (q.x - c.x, q.y - c.y);
                Point::new(dx * co + dy * s + c.x, -dx * s + dy * co + c.y)
            });
            (t, moved)
        })
        .collect();
    pick(pts, cands, p.allow_artifacts, rng).map_or(Step::Skipped, Step::Rotation)
}

/// Chooses one candidate uniformly (only those inside the unit square without artifacts),
/// writes it to `pts` and returns its parameter; `None` leaves `pts` unchanged.
fn pick<R: Rng + ?Sized>(
    pts: &mut [Point; 4],
    cands: Vec<(f64, [Point; 4])>,
    allow_artifacts: bool,
    rng: &mut R,
) -> Option<f64> {
    let valid: Vec<(f64, [Point; 4])> = cands
        .into_iter()
        .filter(|(_, c)| allow_artifacts || inside(c))
        .collect();
    let (v, chosen) = valid.choose(rng)?;
    *pts = *chosen;
    Some(*v)
}

/// The corner-perturbation variant (fidelity §1.2): a random square patch whose corners move by
/// integers in `[−rho, rho]`; returns the inverse of the patch → perturbed map, as the reference.
fn sample_corner_homography<R: Rng + ?Sized>(
    width: usize,
    height: usize,
    c: &CornerHomographyParams,
    rng: &mut R,
) -> Result<Homography> {
    let (src, dst) = corner_points(width, height, c, rng)?;
    Ok(perspective_transform(&src, &dst)?.inverse())
}

/// The patch corners (TL, TR, BR, BL) and their perturbed positions.
fn corner_points<R: Rng + ?Sized>(
    width: usize,
    height: usize,
    c: &CornerHomographyParams,
    rng: &mut R,
) -> Result<([Point; 4], [Point; 4])> {
    let need = 2 * c.rho + c.patch_size;
    if width < need || height < need {
        return Err(Error::invalid(
            "image size",
            format!("{width}x{height}"),
            format!("corner_homography needs at least 2*rho + patch_size = {need} pixels per side"),
        ));
    }
    let (rho, size) = (c.rho as i64, c.patch_size as i64);
    let x = rng.random_range(rho..=width as i64 - rho - size);
    let y = rng.random_range(rho..=height as i64 - rho - size);
    let corners = [(x, y), (x + size, y), (x + size, y + size), (x, y + size)];
    let src = corners.map(|(u, v)| Point::new(u as f64, v as f64));
    let dst = corners.map(|(u, v)| {
        let du = rng.random_range(-rho..=rho);
        let dv = rng.random_range(-rho..=rho);
        Point::new((u + du) as f64, (v + dv) as f64)
    });
    Ok((src, dst))
}

#[cfg(test)]
mod tests;
