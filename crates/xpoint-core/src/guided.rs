//! Guided matching: once a first robust estimate exists, match again among keypoints that the
//! estimate brings near each other, and estimate again. Across a spectral gap the nearest
//! descriptor over the whole image is often wrong while the nearest among a few geometric
//! candidates is right, so the second round finds matches the first could not.

use serde::{Deserialize, Serialize};

use crate::{Error, Features, Homography, Match, Matches, Result};

/// Settings of guided matching (`infer.guided`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidedConfig {
    /// A second-image keypoint is a candidate when it lies within this distance of the first
    /// keypoint's predicted position, in pixels (8).
    pub radius_px: f64,
    /// Rounds of matching and estimating again (1); each starts from the last estimate.
    pub rounds: usize,
}

impl Default for GuidedConfig {
    fn default() -> Self {
        GuidedConfig {
            radius_px: 8.0,
            rounds: 1,
        }
    }
}

impl GuidedConfig {
    /// Checks the radius and the rounds; errors name the key.
    pub fn validate(&self) -> Result<()> {
        if !(self.radius_px.is_finite() && self.radius_px > 0.0) {
            return Err(Error::invalid(
                "radius_px",
                self.radius_px,
                "must be a positive number of pixels",
            ));
        }
        if self.rounds == 0 {
            return Err(Error::invalid("rounds", 0, "at least 1"));
        }
        Ok(())
    }
}

/// Mutual nearest neighbours by descriptor distance (L2) among the pairs whose second keypoint
/// lies within `radius` px of `h` applied to the first: for each first keypoint its nearest
/// candidate, kept when that candidate's nearest among the first keypoints predicted near it is
/// the same keypoint. Both feature sets need descriptors of one length.
pub fn guided_matches(a: &Features, b: &Features, h: &Homography, radius: f64) -> Result<Matches> {
    let (Some(da), Some(db)) = (&a.descriptors, &b.descriptors) else {
        return Err(Error::msg(
            "guided matching needs descriptors in both images",
        ));
    };
    if da.dim() != db.dim() {
        return Err(Error::SizeMismatch {
            what: format!("descriptors of length {} and {}", da.dim(), db.dim()),
        });
    }
    let r2 = radius * radius;
    // Second keypoints in cells of side `radius`, so each prediction looks at 3×3 cells.
    let cell = radius.max(1.0);
    let key = |x: f64, y: f64| ((x / cell).floor() as i64, (y / cell).floor() as i64);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
    for (j, k) in b.keypoints.iter().enumerate() {
        grid.entry(key(f64::from(k.x), f64::from(k.y)))
            .or_default()
            .push(j);
    }
    let dist = |i: usize, j: usize| -> f32 {
        da.row(i)
            .iter()
            .zip(db.row(j))
            .map(|(p, q)| (p - q) * (p - q))
            .sum()
    };
    // best_a[i] = (j, d); best_b[j] = (i, d), over the geometric candidates only.
    let mut best_a: Vec<Option<(usize, f32)>> = vec![None; a.len()];
    let mut best_b: Vec<Option<(usize, f32)>> = vec![None; b.len()];
    for (i, k) in a.keypoints.iter().enumerate() {
        let Some(p) = h.try_apply(k.point()) else {
            continue;
        };
        if !p.is_finite() {
            continue;
        }
        let (cx, cy) = key(p.x, p.y);
        for gx in cx - 1..=cx + 1 {
            for gy in cy - 1..=cy + 1 {
                for &j in grid.get(&(gx, gy)).map(Vec::as_slice).unwrap_or(&[]) {
                    let q = b.keypoints[j].point();
                    let (dx, dy) = (q.x - p.x, q.y - p.y);
                    if dx * dx + dy * dy > r2 {
                        continue;
                    }
                    let d = dist(i, j);
                    if best_a[i].is_none_or(|(_, bd)| d < bd) {
                        best_a[i] = Some((j, d));
                    }
                    if best_b[j].is_none_or(|(_, bd)| d < bd) {
                        best_b[j] = Some((i, d));
                    }
                }
            }
        }
    }
    let matches = best_a
        .iter()
        .enumerate()
        .filter_map(|(i, m)| {
            let (j, d) = (*m)?;
            (best_b[j]?.0 == i).then_some(Match {
                query: i,
                train: j,
                distance: d.sqrt(),
            })
        })
        .collect();
    Ok(Matches { matches })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Descriptors, Keypoint};

    fn features(pts: &[(f32, f32)], desc: &[f32]) -> Features {
        let kps = pts.iter().map(|&(x, y)| Keypoint::new(x, y, 1.0)).collect();
        Features::new(kps, Some(Descriptors::new(1, desc.to_vec()).unwrap())).unwrap()
    }

    #[test]
    fn only_geometric_candidates_compete() {
        let shift =
            Homography::from_rows([[1.0, 0.0, 10.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        // a0 → (10, 0): b0 is there but its descriptor is far; b1 has a0's descriptor but sits
        // 50 px away, so guided matching pairs a0 with b0. a1 → (60, 0) finds b1 (its twin).
        let a = features(&[(0.0, 0.0), (50.0, 0.0)], &[0.0, 0.9]);
        let b = features(&[(11.0, 1.0), (60.0, 0.0)], &[0.8, 0.0]);
        let m = guided_matches(&a, &b, &shift, 8.0).unwrap();
        let pairs: Vec<(usize, usize)> = m.matches.iter().map(|m| (m.query, m.train)).collect();
        assert_eq!(pairs, [(0, 0), (1, 1)]);
        assert!((m.matches[0].distance - 0.8).abs() < 1e-6);
        // Nothing within 0.5 px of (10, 0) and (60, 0) but b1.
        let m = guided_matches(&a, &b, &shift, 0.5).unwrap();
        assert_eq!(m.len(), 1);
    }

    #[test]
    fn mutual_check_keeps_the_closer_descriptor() {
        // Two first keypoints predicted onto one second keypoint: the closer descriptor wins.
        let id = Homography::identity();
        let a = features(&[(0.0, 0.0), (2.0, 0.0)], &[0.5, 0.1]);
        let b = features(&[(1.0, 0.0)], &[0.0]);
        let m = guided_matches(&a, &b, &id, 4.0).unwrap();
        assert_eq!((m.len(), m.matches[0].query), (1, 1));
    }

    #[test]
    fn bad_input_is_an_error() {
        let id = Homography::identity();
        let a = features(&[(0.0, 0.0)], &[0.0]);
        let plain = Features::new(vec![Keypoint::new(0.0, 0.0, 1.0)], None).unwrap();
        assert!(guided_matches(&a, &plain, &id, 4.0).is_err());
        let wide = Features::new(
            vec![Keypoint::new(0.0, 0.0, 1.0)],
            Some(Descriptors::new(2, vec![0.0, 0.0]).unwrap()),
        )
        .unwrap();
        assert!(guided_matches(&a, &wide, &id, 4.0).is_err());
        assert!(GuidedConfig {
            radius_px: 0.0,
            rounds: 1
        }
        .validate()
        .is_err());
        assert!(GuidedConfig {
            radius_px: 4.0,
            rounds: 0
        }
        .validate()
        .is_err());
    }
}
