//! Homographic adaptation routes each slot of a pair to its spectrum's detector.
#![allow(clippy::unwrap_used)]

use super::*;
use crate::labels::Window;
use xpoint_core::{Features, Keypoint};

/// One keypoint whose column says which spectrum the detector was bound to (none: 50).
#[derive(Debug)]
struct Tagged(Option<Spectrum>, bool);

impl Detector for Tagged {
    fn detect(&self, _: &Image) -> Result<Features> {
        let x = match self.0 {
            Some(Spectrum::Optical) => 10.0,
            Some(Spectrum::Thermal) => 30.0,
            None => 50.0,
        };
        Features::new(vec![Keypoint::new(x, 20.0, 1.0)], None)
    }

    fn for_spectrum(&self, s: Spectrum) -> Option<Box<dyn Detector>> {
        self.1
            .then(|| Box::new(Tagged(Some(s), false)) as Box<dyn Detector>)
    }
}

fn column(map: &ProbMap) -> Vec<usize> {
    (0..map.data.len())
        .filter(|&i| map.data[i] > 0.0)
        .map(|i| i % map.width)
        .collect()
}

/// A detector that treats the spectra apart (a multispectral network) sees the pair's
/// first image as optical and the second as thermal, in every view; any other sees both
/// alike.
#[test]
fn each_slot_is_detected_as_its_spectrum() {
    let img = Image::from_gray(64, 48, vec![0.5; 64 * 48]).unwrap();
    let settings = AdaptationSettings {
        num_homographies: 1,
        homographies: HomographyParams::default(),
        erosion_radius: 0,
        mask_border: false,
        min_count: 0,
        detection_threshold: 0.5,
        nms_size: 0,
        top_k: 0,
        reference_compat: false,
        soft_maps: false,
    };
    for (routed, want) in [(true, [10, 30]), (false, [50, 50])] {
        let rule = Box::new(Window::new(5, true).unwrap());
        let a = HomographicAdaptation::new(Box::new(Tagged(None, routed)), rule, settings.clone())
            .unwrap();
        for (slot, x) in want.into_iter().enumerate() {
            assert_eq!(
                column(&a.detect(slot, &img).unwrap()),
                vec![x],
                "slot {slot}"
            );
        }
    }
}
