//! The evaluation metrics of fidelity §7.5 (repeatability, matching score, homography estimation
//! accuracy, and the descriptors' NN-mAP that the reference reports beside them) and the
//! ReDFeat landmark protocol, as pure functions on points and homographies.
//!
//! Each function works on one test pair; the means over a test set are plain averages, with
//! the reference's rules for pairs that have nothing to measure (see each function). NN-mAP
//! is the exception: as the reference, [`nn_map`] pools the pairs' matches into one ranking by
//! descriptor distance (a match is correct when `‖H_gt·p − q‖ ≤ th`; `n_gt` counts the query
//! keypoints with a partner within `th`, summed over pairs; AP uses the interpolated
//! precision) and reports `½ (AP_first + AP_second)`; nothing to measure gives 0. Test
//! pairs follow the protocol of fidelity §7.6: the *slot homographies* `H_first` and `H_second`
//! map the unwarped crop onto each image (one of them is the identity), and the ground truth
//! from the first image to the second is `H_gt = H_second · H_first⁻¹`.

mod homography;
mod landmarks;
mod matching_score;
mod nn_map;
mod repeatability;

pub use homography::*;
pub use landmarks::*;
pub use matching_score::*;
pub use nn_map::*;
pub use repeatability::*;

/// The arithmetic mean, `None` for no values.
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The mean of the defined values (a skipped pair is `None`), `None` when none is defined.
pub fn mean_defined(values: &[Option<f64>]) -> Option<f64> {
    let defined: Vec<f64> = values.iter().flatten().copied().collect();
    mean(&defined)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_skip_undefined_values() {
        assert_eq!(mean(&[]), None);
        // (1 + 2 + 6) / 3 = 3
        assert_eq!(mean(&[1.0, 2.0, 6.0]), Some(3.0));
        // (0.5 + 0.25) / 2 = 0.375; the skipped pair does not count.
        assert_eq!(mean_defined(&[Some(0.5), None, Some(0.25)]), Some(0.375));
        assert_eq!(mean_defined(&[None, None]), None);
    }
}
