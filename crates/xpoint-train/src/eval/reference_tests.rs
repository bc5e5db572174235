//! The reference protocol against hand-computed cases: classical maps (NMS, duplicates, the
//! last descriptor winning, `align_corners` sampling), a learned map masked before NMS, and
//! estimates without the `min_inliers` gate.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor};
use xpoint_core::pipeline::Pipeline;
use xpoint_core::traits::{Detector, Estimate, Matcher, ProbMap, Rejector};
use xpoint_core::{
    Descriptors, Features, Homography, Image, Keypoint, Match, Matches, Point, Result,
};
use xpoint_geometry::warp::Mask;
use xpoint_model::{extract_keypoints, sample_descriptors, ExtractConfig};

use super::reference::{detect, ClassicalExtract, DenseDescriptors};
use super::*;
use crate::config::EvalConfig;

const W: usize = 64;
const H: usize = 64;

/// A classical detector returning fixed keypoints and descriptors.
#[derive(Debug)]
struct Fixed(Vec<(f32, f32, [f32; 2])>);
impl Detector for Fixed {
    fn detect(&self, _: &Image) -> Result<Features> {
        let kps = self.0.iter().map(|&(x, y, _)| Keypoint::new(x, y, 1.0));
        let mut d = Descriptors::empty(2);
        for (_, _, row) in &self.0 {
            d.push(row)?;
        }
        Features::new(kps.collect(), Some(d))
    }
}

fn image() -> Image {
    Image::filled(W, H, 0.5).unwrap()
}

fn full() -> Mask {
    Mask::filled(W, H, true).unwrap()
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-6, "{a:?} vs {b:?}");
    }
}

#[test]
fn classical_keypoints_are_suppressed_collapsed_and_the_last_descriptor_wins() {
    let det = Fixed(vec![
        (3.0, 10.0, [0.6, 0.8]),   // M: kept
        (9.0, 10.0, [1.0, 0.0]),   // N: suppressed by M (dx 6), its descriptor stays in the map
        (10.4, 10.0, [5.0, 5.0]),  // pixel (10, 10), overwritten by the next one
        (10.5, 10.0, [0.0, 1.0]),  // half to even: pixel (10, 10) too; kept (dx 7 from M)
        (14.0, 10.0, [0.0, -1.0]), // within 8 px of (10, 10): suppressed
    ]);
    let d = detect(&det, &image(), &full(), &ClassicalExtract::default()).unwrap();
    let kps: Vec<(f32, f32, f32)> = d
        .features
        .keypoints
        .iter()
        .map(|k| (k.x, k.y, k.score))
        .collect();
    assert_eq!(kps, [(3.0, 10.0, 1.0), (10.0, 10.0, 1.0)]);
    assert_eq!(d.pixels, [(3, 10), (10, 10)]);
    let desc = d.features.descriptors.unwrap();
    // M is alone in its 2×2 window: its own descriptor.
    close(desc.row(0), &[0.6, 0.8]);
    // (10, 10) samples at (9.84375, 9.84375): weights 27/32 and 5/32 per axis, so
    // N (9, 10) gets 5·27/1024 and the last descriptor at (10, 10) gets 27·27/1024.
    let n = (5.0f32 * 5.0 + 27.0 * 27.0).sqrt();
    close(desc.row(1), &[5.0 / n, 27.0 / n]);
}

#[test]
fn align_corners_sampling_mixes_zeros_and_neighbours_like_grid_sample() {
    let kps = [
        Keypoint::new(40.0, 40.0, 1.0),
        Keypoint::new(39.0, 40.0, 1.0),
        Keypoint::new(0.0, 63.0, 1.0),
    ];
    let rows = Descriptors::new(2, vec![3.0, 4.0, 1.0, 0.0, 2.0, 0.0]).unwrap();
    let dense = DenseDescriptors::new(&kps, &rows, W, H);
    // (40, 40) reads (39.375, 39.375): weight 0.375² on itself, 0.625·0.375 on (39, 40),
    // zeros on the row above.
    close(
        &dense.interpolate(&kps[0]),
        &[0.140625 * 3.0 + 0.234375, 0.140625 * 4.0],
    );
    // Alone, a descriptor shrinks by the zeros mixed in, and normalisation restores it.
    let lone = DenseDescriptors::new(&kps[..1], &rows, W, H);
    close(&lone.interpolate(&kps[0]), &[0.421875, 0.5625]);
    close(lone.sample(&kps[..1]).unwrap().row(0), &[0.6, 0.8]);
    // Column x = 0 is read exactly; y = 63 reads at 62.015625, mostly the empty row above.
    close(&dense.interpolate(&kps[2]), &[2.0 * 0.015625, 0.0]);
    // The same numbers as the learned sampler on the full-resolution dense map.
    let mut map = vec![0.0f32; 2 * W * H];
    for (i, k) in kps.iter().enumerate() {
        for c in 0..2 {
            map[c * W * H + k.y as usize * W + k.x as usize] = rows.row(i)[c];
        }
    }
    let t = Tensor::from_vec(map, (2, H, W), &Device::Cpu).unwrap();
    let want = sample_descriptors(&t, &kps, H, W)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let got = dense.sample(&kps).unwrap();
    for (i, w) in want.iter().enumerate() {
        close(got.row(i), w);
    }
    // A keypoint with only zeros around stays zero.
    let empty = DenseDescriptors::new(&[], &rows, W, H);
    close(empty.sample(&kps[..1]).unwrap().row(0), &[0.0, 0.0]);
}

/// A learned-like detector: a fixed probability map, extracted as the learned detector does.
#[derive(Debug)]
struct Soft(ProbMap);
impl Soft {
    fn features(map: &ProbMap) -> Result<Features> {
        let t = Tensor::from_vec(map.data.clone(), (map.height, map.width), &Device::Cpu)?;
        let kps = extract_keypoints(&t, &ExtractConfig::default())?;
        let mut d = Descriptors::empty(2);
        for k in &kps {
            d.push(&[k.x, k.y])?;
        }
        Features::new(kps, Some(d))
    }
}
impl Detector for Soft {
    fn detect(&self, _: &Image) -> Result<Features> {
        Soft::features(&self.0)
    }
    fn probability_map(&self, _: &Image) -> Result<Option<ProbMap>> {
        Ok(Some(self.0.clone()))
    }
    fn detect_from_maps(
        &self,
        _: &Image,
        derive: &dyn Fn(&ProbMap) -> Vec<ProbMap>,
    ) -> Result<Option<Vec<Features>>> {
        derive(&self.0)
            .iter()
            .map(Soft::features)
            .collect::<Result<_>>()
            .map(Some)
    }
}

/// Matches keypoint i to keypoint i.
#[derive(Debug)]
struct ByIndex;
impl Matcher for ByIndex {
    fn match_features(&self, a: &Features, b: &Features) -> Result<Matches> {
        let matches = (0..a.len().min(b.len()))
            .map(|i| Match {
                query: i,
                train: i,
                distance: 0.0,
            })
            .collect();
        Ok(Matches { matches })
    }
}

/// The identity with the first `.0` correspondences as inliers; nothing below four.
#[derive(Debug)]
struct Claims(usize);
impl Rejector for Claims {
    fn estimate(&self, src: &[Point], _: &[Point]) -> Result<Estimate> {
        if src.len() < 4 {
            return Ok(Estimate::none(src.len(), 0, "fewer than 4"));
        }
        Ok(Estimate {
            homography: Some(Homography::identity()),
            inliers: (0..src.len()).map(|i| i < self.0).collect(),
            iterations: 1,
            reason: None,
        })
    }
}

fn pair(masks: [Mask; 2]) -> MaterialisedPair {
    MaterialisedPair {
        name: "p.png".into(),
        first: image(),
        second: image(),
        h_gt: Homography::identity(),
        slots: [Homography::identity(), Homography::identity()],
        masks,
    }
}

fn options(protocol: EvalProtocol) -> EvalOptions {
    let cfg = EvalConfig {
        protocol,
        ..EvalConfig::default()
    };
    EvalOptions::from_config(&cfg, None, false, ReportMeta::default())
}

#[test]
fn a_learned_map_is_masked_before_nms_except_for_repeatability() {
    // A strong peak outside the mask (x < 8) suppresses a weaker valid one 4 px away.
    let mut map = ProbMap::zeros(W, H);
    map.data[10 * W + 5] = 0.9;
    map.data[10 * W + 9] = 0.5;
    let mask = Mask::new(W, H, (0..W * H).map(|i| u8::from(i % W >= 8)).collect()).unwrap();
    let det = Soft(map);
    let d = detect(&det, &image(), &mask, &ClassicalExtract::default()).unwrap();
    let kps: Vec<(f32, f32)> = d.features.keypoints.iter().map(|k| (k.x, k.y)).collect();
    assert_eq!(kps, [(9.0, 10.0)]);
    close(d.features.descriptors.unwrap().row(0), &[9.0, 10.0]);
    // Repeatability: NMS on the unmasked map keeps the invalid peak only, which the mask drops.
    assert!(d.pixels.is_empty(), "{:?}", d.pixels);
    // Native masks after NMS: no keypoint survives.
    let pipeline = Pipeline::new(Box::new(det), Box::new(ByIndex), Box::new(Claims(4)));
    let p = pair([mask.clone(), mask]);
    let (native, _) = evaluate_pair(&pipeline, &p, &options(EvalProtocol::Native)).unwrap();
    let (reference, _) = evaluate_pair(&pipeline, &p, &options(EvalProtocol::Reference)).unwrap();
    assert_eq!((native.keypoints, reference.keypoints), ([0, 0], [1, 1]));
    assert_eq!(reference.repeatability[0], None);
}

#[test]
fn four_matches_with_few_inliers_count_under_reference_only() {
    let corners = [(8.0, 8.0), (40.0, 8.0), (8.0, 40.0), (40.0, 40.0)];
    let kps = corners
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| (x, y, [i as f32, 1.0]))
        .collect();
    let pipeline = Pipeline::new(Box::new(Fixed(kps)), Box::new(ByIndex), Box::new(Claims(2)));
    let p = pair([full(), full()]);
    let (native, _) = evaluate_pair(&pipeline, &p, &options(EvalProtocol::Native)).unwrap();
    assert!(native.homography.is_none());
    assert!(
        native.reason.as_deref().unwrap().contains("only 2 inliers"),
        "{native:?}"
    );
    let (reference, reg) = evaluate_pair(&pipeline, &p, &options(EvalProtocol::Reference)).unwrap();
    assert_eq!((reference.matches, reference.inliers), (4, 2));
    assert!(reference.homography.is_some());
    assert_eq!(reference.corner_error, 0.0);
    assert_eq!(reg.first.len(), 4);
    // The report names the protocol.
    let opts = options(EvalProtocol::Reference);
    let report = Report::from_results(opts.meta.clone(), &opts.thresholds, &[reference]);
    assert_eq!(report.protocol, EvalProtocol::Reference);
    let json = serde_json::to_string(&report).unwrap();
    assert!(json.contains(r#""protocol":"reference""#), "{json}");
    // Reports written before the protocol existed read back as native.
    let mut old = serde_json::to_value(&report).unwrap();
    old.as_object_mut().unwrap().remove("protocol");
    let old: Report = serde_json::from_value(old).unwrap();
    assert_eq!(old.protocol, EvalProtocol::Native);
}

#[test]
fn pooled_or_guided_pipelines_are_refused_under_reference() {
    let one = || Box::new(Fixed(vec![(8.0, 8.0, [1.0, 0.0])]));
    let pipeline = Pipeline::new(one(), Box::new(ByIndex), Box::new(Claims(4)))
        .with_branch(one(), Box::new(ByIndex));
    let e = evaluate_pair(
        &pipeline,
        &pair([full(), full()]),
        &options(EvalProtocol::Reference),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("eval.protocol") && e.contains("infer.pool"),
        "{e}"
    );
}
