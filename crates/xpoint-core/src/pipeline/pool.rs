//! Pooled correspondences: extra detector/matcher branches (`infer.pool`) whose matches join
//! the main branch's before the one robust estimate, so that a pair registers when either
//! pipeline finds enough inliers, and better when both do.

use serde::{Deserialize, Serialize};

use crate::registry::{DetectorConfig, MatcherConfig};
use crate::{Descriptors, Features, Match, Matches, Point, Result};

/// One extra branch of `infer.pool`: a detector and the matcher of its descriptors.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Branch {
    /// Keypoints and descriptors.
    pub detector: Box<dyn DetectorConfig>,
    /// Matching of this detector's descriptors.
    pub matcher: Box<dyn MatcherConfig>,
}

/// One branch's features of both images and its matches.
#[derive(Debug)]
pub(super) struct Part {
    pub fa: Features,
    pub fb: Features,
    pub matches: Matches,
}

/// The matched positions of every part, in part order.
pub(super) fn pooled_points(
    parts: &[Part],
    matches: &[&Matches],
) -> Result<(Vec<Point>, Vec<Point>)> {
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for (p, m) in parts.iter().zip(matches) {
        let (a, b) = m.points(&p.fa, &p.fb)?;
        src.extend(a);
        dst.extend(b);
    }
    Ok((src, dst))
}

/// The parts joined into one feature set per image and one match list (indices shifted to the
/// joined sets, in the order of [`pooled_points`]). Descriptors are kept when every part has
/// them with one length, else dropped.
pub(super) fn join(parts: Vec<Part>) -> Result<(Features, Features, Matches)> {
    let (mut offset_a, mut offset_b) = (0, 0);
    let mut matches = Vec::new();
    let (mut fas, mut fbs) = (Vec::new(), Vec::new());
    for p in parts {
        matches.extend(p.matches.matches.iter().map(|m| Match {
            query: m.query + offset_a,
            train: m.train + offset_b,
            distance: m.distance,
        }));
        offset_a += p.fa.len();
        offset_b += p.fb.len();
        fas.push(p.fa);
        fbs.push(p.fb);
    }
    Ok((concat(fas)?, concat(fbs)?, Matches { matches }))
}

fn concat(sets: Vec<Features>) -> Result<Features> {
    let dims: Vec<Option<usize>> = sets
        .iter()
        .map(|f| f.descriptors.as_ref().map(Descriptors::dim))
        .collect();
    let same = dims
        .first()
        .copied()
        .flatten()
        .filter(|d| dims.iter().all(|x| *x == Some(*d)));
    let mut keypoints = Vec::new();
    let mut descriptors = same.map(Descriptors::empty);
    for f in sets {
        keypoints.extend(f.keypoints.iter().copied());
        if let (Some(out), Some(d)) = (descriptors.as_mut(), &f.descriptors) {
            for i in 0..d.len() {
                out.push(d.row(i))?;
            }
        }
    }
    Features::new(keypoints, descriptors)
}
