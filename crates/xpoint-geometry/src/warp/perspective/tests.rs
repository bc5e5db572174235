//! Tests of `perspective`.

use super::*;
use xpoint_core::testutil::read_npy as read_fixture;
use xpoint_core::testutil::shared_dir;

fn ramp(w: usize, h: usize) -> Image {
    let data = (0..w * h)
        .map(|i| (i % w) as f32 / (w - 1) as f32 * 0.5 + (i / w) as f32 / h as f32 * 0.25)
        .collect();
    Image::from_gray(w, h, data).unwrap()
}

fn translation(tx: f64, ty: f64) -> Homography {
    Homography::from_rows([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).unwrap()
}

#[test]
fn matches_opencv_fixtures() {
    let Some(shared) = shared_dir("warp_perspective::matches_opencv_fixtures") else {
        return;
    };
    let dir = shared.join("fixtures").join("warp");
    let images = read_fixture(dir.join("images.npy"));
    let hs = read_fixture(dir.join("H.npy"));
    let (n, h, w) = (images.shape[0], images.shape[1], images.shape[2]);
    assert_eq!(hs.shape, vec![n, 3, 3, 3]);
    let modes = [
        ("constant", Border::Constant(0.0)),
        ("replicate", Border::Replicate),
        ("reflect", Border::Reflect),
        ("reflect101", Border::Reflect101),
    ];
    for (iname, interp) in [
        ("linear", Interpolation::Bilinear),
        ("nearest", Interpolation::Nearest),
    ] {
        for (bname, border) in modes {
            let want = read_fixture(dir.join(format!("warp_{iname}_{bname}.npy")));
            assert_eq!(want.shape, vec![n, 3, h, w]);
            let (mut max_err, mut differing) = (0.0f64, 0usize);
            for i in 0..n {
                let px = &images.data[i * h * w..(i + 1) * h * w];
                let img = Image::from_gray(w, h, px.iter().map(|&v| v as f32).collect());
                let img = img.unwrap();
                for j in 0..3 {
                    let k = (i * 3 + j) * 9;
                    let m = &hs.data[k..k + 9];
                    let hom = Homography::from_rows([
                        [m[0], m[1], m[2]],
                        [m[3], m[4], m[5]],
                        [m[6], m[7], m[8]],
                    ])
                    .unwrap();
                    let got = warp_perspective(&img, &hom, w, h, interp, border).unwrap();
                    let off = (i * 3 + j) * h * w;
                    for (a, b) in got.data().iter().zip(&want.data[off..off + h * w]) {
                        let e = (f64::from(*a) - b).abs();
                        max_err = max_err.max(e);
                        differing += usize::from(e > 1e-6);
                    }
                }
            }
            let frac_same = 1.0 - differing as f64 / (n * 3 * h * w) as f64;
            eprintln!("warp {iname} {bname}: max |err| = {max_err:e}, identical {frac_same}");
            match interp {
                Interpolation::Bilinear => assert!(max_err <= 1e-4, "{iname} {bname}"),
                Interpolation::Nearest => assert!(frac_same >= 0.999, "{iname} {bname}"),
            }
        }
    }
}

#[test]
fn borders_follow_opencv_patterns() {
    // abcd with 3 pixels either side.
    let idx = |b| (-3..7).map(|i| border_index(i, 4, b)).collect::<Vec<_>>();
    let s = |v: &[usize]| v.iter().map(|&i| Some(i)).collect::<Vec<_>>();
    assert_eq!(idx(Border::Replicate), s(&[0, 0, 0, 0, 1, 2, 3, 3, 3, 3]));
    assert_eq!(idx(Border::Reflect), s(&[2, 1, 0, 0, 1, 2, 3, 3, 2, 1]));
    assert_eq!(idx(Border::Reflect101), s(&[3, 2, 1, 0, 1, 2, 3, 2, 1, 0]));
    assert_eq!(border_index(-1, 4, Border::Constant(1.0)), None);
    assert_eq!(border_index(-5, 1, Border::Reflect101), Some(0));
    assert_eq!(border_index(-5, 1, Border::Reflect), Some(0));
}

#[test]
fn integer_translation_shifts_pixels() {
    let img = ramp(7, 5);
    let out = warp_perspective(
        &img,
        &translation(2.0, 1.0),
        7,
        5,
        Interpolation::Bilinear,
        Border::Constant(0.25),
    )
    .unwrap();
    assert_eq!(out.get(2, 1, 0), img.get(0, 0, 0));
    assert_eq!(out.get(6, 4, 0), img.get(4, 3, 0));
    assert_eq!(out.get(1, 3, 0), 0.25);
    let near = warp_perspective(
        &img,
        &translation(2.0, 1.0),
        7,
        5,
        Interpolation::Nearest,
        Border::Replicate,
    )
    .unwrap();
    assert_eq!(near.get(0, 0, 0), img.get(0, 0, 0));
    assert_eq!(near.get(5, 3, 0), img.get(3, 2, 0));
}

#[test]
fn channels_are_warped_alike() {
    let gray = ramp(9, 6);
    let rgb = gray.to_rgb();
    let h = Homography::from_rows([[0.9, 0.1, 1.0], [-0.05, 1.1, -0.5], [1e-3, 0.0, 1.0]]).unwrap();
    for interp in [Interpolation::Nearest, Interpolation::Bilinear] {
        let g = warp_perspective(&gray, &h, 8, 7, interp, Border::Reflect101).unwrap();
        let c = warp_perspective(&rgb, &h, 8, 7, interp, Border::Reflect101).unwrap();
        assert_eq!(c.channels(), 3);
        for (i, v) in g.data().iter().enumerate() {
            assert_eq!(&c.data()[3 * i..3 * i + 3], &[*v, *v, *v]);
        }
    }
}

#[test]
fn empty_output_is_an_error() {
    let img = ramp(4, 4);
    let h = Homography::identity();
    let e = warp_perspective(&img, &h, 0, 4, Interpolation::Nearest, Border::Replicate);
    assert!(e.unwrap_err().to_string().contains("0x4"));
    let e =
        warp_perspective_reference_compat(&img, &h, 4, 1, Interpolation::Nearest, Padding::Zeros);
    assert!(e.unwrap_err().to_string().contains("4x1"));
    let tiny = Image::filled(1, 4, 0.5).unwrap();
    assert!(warp_perspective_reference_compat(
        &tiny,
        &h,
        4,
        4,
        Interpolation::Nearest,
        Padding::Zeros
    )
    .is_err());
}

#[test]
fn compat_identity_is_the_kornia_stretch() {
    let (w, h) = (16, 12);
    let img = ramp(w, h);
    for pad in [Padding::Zeros, Padding::Reflection, Padding::Border] {
        let out = warp_perspective_reference_compat(
            &img,
            &Homography::identity(),
            w,
            h,
            Interpolation::Bilinear,
            pad,
        )
        .unwrap();
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let xs = x as f64 * w as f64 / (w as f64 - 1.0) - 0.5;
                let ys = y as f64 * h as f64 / (h as f64 - 1.0) - 0.5;
                let want = xs / (w - 1) as f64 * 0.5 + ys / h as f64 * 0.25;
                let got = f64::from(out.get(x, y, 0));
                assert!(
                    (got - want).abs() < 1e-6,
                    "{pad:?} ({x}, {y}): {got} vs {want}"
                );
            }
        }
    }
    // Nearest rounds the tie x_s = 2.5 to even (2), which is still inside a 3-wide image.
    let img = Image::from_gray(3, 3, (1..=9).map(|v| v as f32).collect()).unwrap();
    let out = warp_perspective_reference_compat(
        &img,
        &Homography::identity(),
        3,
        3,
        Interpolation::Nearest,
        Padding::Zeros,
    )
    .unwrap();
    assert_eq!(out.data(), img.data());
}

#[test]
fn compat_samples_at_the_spec_position() {
    let (w, h) = (20, 15);
    let img = ramp(w, h);
    let hom =
        Homography::from_rows([[0.95, 0.08, 1.5], [-0.06, 1.02, 0.7], [4e-4, -3e-4, 1.0]]).unwrap();
    let out = warp_perspective_reference_compat(
        &img,
        &hom,
        w,
        h,
        Interpolation::Bilinear,
        Padding::Zeros,
    )
    .unwrap();
    let inv = *hom.inverse().matrix();
    let mut checked = 0;
    for y in 0..h {
        for x in 0..w {
            let (xp, yp) = source_position(&inv, x as f64, y as f64);
            let xs = xp * w as f64 / (w as f64 - 1.0) - 0.5;
            let ys = yp * h as f64 / (h as f64 - 1.0) - 0.5;
            if xs < 0.0 || ys < 0.0 || xs > (w - 1) as f64 || ys > (h - 1) as f64 {
                continue;
            }
            let mut want = [0.0f32];
            bilinear(img.data(), w, h, 1, xs, ys, Border::Replicate, &mut want);
            assert!((out.get(x, y, 0) - want[0]).abs() < 1e-6, "({x}, {y})");
            checked += 1;
        }
    }
    assert!(checked > w * h / 2);
}
