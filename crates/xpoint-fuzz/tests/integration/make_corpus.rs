//! Writes the generated part of the seed corpus (see `corpus/README.md`):
//! `cargo test -p xpoint-fuzz --test integration -- --ignored make_corpus`. The files are checked in;
//! rerunning rewrites them (images and safetensors byte for byte).

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma, LumaA, Rgb, Rgba};
use xpoint_fuzz::targets::Ramps;
use xpoint_train::eval::benchmark::{make_benchmark, BenchmarkPair, MakeBenchmarkOptions};
use xpoint_train::eval::{TestSet, TestSetOptions};
use xpoint_train::labels::{LabelHeader, LabelWriter, PairLabels};
use xpoint_train::ExperimentConfig;

fn corpus(target: &str) -> PathBuf {
    let dir = xpoint_fuzz::crate_dir().join("corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A smooth pattern with some structure, so compressed formats stay small.
fn v(x: u32, y: u32, c: u32) -> u32 {
    (x * 37 + y * 23 + c * 71 + (x ^ y) * 5) % 256
}

#[test]
#[ignore = "writes the seed corpus"]
fn images() {
    let dir = corpus("image");
    let save = |img: DynamicImage, name: &str, fmt: ImageFormat| {
        img.save_with_format(dir.join(name), fmt).unwrap();
    };
    let gray8 = |w, h| ImageBuffer::from_fn(w, h, |x, y| Luma([v(x, y, 0) as u8]));
    let rgb8 = |w, h| {
        ImageBuffer::from_fn(w, h, |x, y| {
            Rgb([v(x, y, 0) as u8, v(x, y, 1) as u8, v(x, y, 2) as u8])
        })
    };
    let gray16 = |w, h| ImageBuffer::from_fn(w, h, |x, y| Luma([(v(x, y, 0) * 257) as u16]));
    let rgb16 = |w, h| {
        ImageBuffer::from_fn(w, h, |x, y| {
            Rgb([
                (v(x, y, 0) * 257) as u16,
                (v(x, y, 1) * 250) as u16,
                (v(x, y, 2) * 3) as u16,
            ])
        })
    };
    let rgba8 = ImageBuffer::from_fn(8, 6, |x, y| {
        Rgba([v(x, y, 0) as u8, v(x, y, 1) as u8, 90, (x * 30) as u8])
    });
    let gray_alpha8 = ImageBuffer::from_fn(8, 6, |x, y| LumaA([v(x, y, 0) as u8, (y * 40) as u8]));
    use DynamicImage as D;
    use ImageFormat as F;
    save(D::ImageLuma8(gray8(16, 12)), "gray8.png", F::Png);
    save(D::ImageRgb8(rgb8(16, 12)), "rgb8.png", F::Png);
    save(D::ImageRgba8(rgba8.clone()), "rgba8.png", F::Png);
    save(D::ImageLumaA8(gray_alpha8), "gray-alpha8.png", F::Png);
    save(D::ImageLuma16(gray16(16, 12)), "gray16.png", F::Png);
    save(D::ImageRgb16(rgb16(8, 6)), "rgb16.png", F::Png);
    // Above the target's 4096-pixel working size: the shrinking path.
    save(D::ImageLuma8(gray8(80, 60)), "gray8-80x60.png", F::Png);
    save(D::ImageLuma8(gray8(16, 16)), "gray8.jpg", F::Jpeg);
    save(D::ImageRgb8(rgb8(16, 16)), "rgb8.jpg", F::Jpeg);
    save(D::ImageLuma8(gray8(16, 12)), "gray8.tif", F::Tiff);
    save(D::ImageRgb8(rgb8(8, 6)), "rgb8.tif", F::Tiff);
    save(D::ImageLuma16(gray16(16, 12)), "gray16.tif", F::Tiff);
    save(D::ImageRgb16(rgb16(8, 6)), "rgb16.tif", F::Tiff);
    save(D::ImageRgb8(rgb8(16, 12)), "rgb8.bmp", F::Bmp);
    save(D::ImageLuma8(gray8(16, 12)), "gray8.bmp", F::Bmp);
    save(D::ImageRgba8(rgba8), "rgba8.bmp", F::Bmp);
}

#[test]
#[ignore = "writes the seed corpus"]
fn safetensors() {
    let dir = corpus("checkpoint-safetensors");
    let cpu = &Device::Cpu;
    let ramp = |n: usize, shape: &[usize]| {
        let v: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
        Tensor::from_vec(v, shape, cpu).unwrap()
    };
    // The first layers of the reference's names (`module.` prefix, an integer counter).
    let encoder = vec![
        (
            "module.encoder.1.weight".to_string(),
            ramp(576, &[64, 1, 3, 3]),
        ),
        ("module.encoder.1.bias".to_string(), ramp(64, &[64])),
        ("module.encoder.3.weight".to_string(), ramp(64, &[64])),
        ("module.encoder.3.bias".to_string(), ramp(64, &[64])),
        (
            "module.encoder.3.num_batches_tracked".to_string(),
            Tensor::new(7i64, cpu).unwrap(),
        ),
    ];
    xpoint_nn::checkpoint::save_safetensors(&dir.join("encoder.safetensors"), &encoder).unwrap();
    // Every dtype the reader converts, a scalar and an empty tensor.
    let mixed = vec![
        (
            "a.f16".to_string(),
            ramp(6, &[2, 3]).to_dtype(DType::F16).unwrap(),
        ),
        (
            "b.bf16".to_string(),
            ramp(4, &[4]).to_dtype(DType::BF16).unwrap(),
        ),
        (
            "c.f64".to_string(),
            ramp(3, &[3, 1]).to_dtype(DType::F64).unwrap(),
        ),
        ("d.scalar".to_string(), Tensor::new(2.5f32, cpu).unwrap()),
        (
            "e.empty".to_string(),
            Tensor::zeros((0, 3), DType::F32, cpu).unwrap(),
        ),
        ("f.u8".to_string(), Tensor::new(&[1u8, 2, 3], cpu).unwrap()),
    ];
    xpoint_nn::checkpoint::save_safetensors(&dir.join("dtypes.safetensors"), &mixed).unwrap();
}

#[test]
#[ignore = "writes the seed corpus"]
fn labels() {
    let dir = corpus("labels-jsonl");
    let path = dir.join("two-pairs.jsonl");
    let _ = std::fs::remove_file(&path);
    let cfg = serde_json::json!({ "detector": { "type": "rift2" }, "num_homographies": 10 });
    let header = LabelHeader::new(["vis".into(), "ir".into()], cfg);
    let (mut w, _) = LabelWriter::open(&path, &header).unwrap();
    w.append(&PairLabels {
        name: "a.png".into(),
        width: 48,
        height: 40,
        shared: false,
        first: vec![[3, 1], [10, 2], [40, 30]],
        second: vec![[4, 1], [47, 39]],
    })
    .unwrap();
    w.append(&PairLabels {
        name: "b.png".into(),
        width: 48,
        height: 40,
        shared: true,
        first: vec![[5, 5], [20, 9]],
        second: vec![[5, 5], [20, 9]],
    })
    .unwrap();
}

#[cfg(feature = "hdf5")]
#[test]
#[ignore = "writes the seed corpus"]
fn labels_hdf5() {
    use hdf5_metno as h5;
    let path = corpus("labels-hdf5").join("two-layouts.hdf5");
    let f = h5::File::create(&path).unwrap();
    let write = |g: &h5::Group, key: &str, rows: &[i64]| {
        let ds = g
            .new_dataset::<i64>()
            .shape([rows.len() / 2, 2])
            .create(key)
            .unwrap();
        ds.write_raw(rows).unwrap();
    };
    let g = f.create_group("a.png").unwrap();
    write(&g, "keypoints_optical", &[5, 2, 1, 3, 30, 40]);
    write(&g, "keypoints_thermal", &[0, 0, 39, 47]);
    let g = f.create_group("b.png").unwrap();
    write(&g, "keypoints", &[7, 9]);
}

#[test]
#[ignore = "writes the seed corpus"]
fn test_set() {
    let opts = TestSetOptions {
        crop: (32, 24),
        seed: 3,
        ..TestSetOptions::default()
    };
    let set = TestSet::generate(&Ramps::new(), "ramps", &opts).unwrap();
    set.save(corpus("test-set").join("two-pairs.json")).unwrap();
}

#[test]
#[ignore = "writes the seed corpus"]
fn benchmark() {
    let dir = corpus("benchmark");
    let out = tempfile::tempdir().unwrap();
    let opts = MakeBenchmarkOptions {
        seed: 5,
        ..MakeBenchmarkOptions::default()
    };
    make_benchmark(&Ramps::new(), "ramps", out.path(), &opts).unwrap();
    std::fs::copy(out.path().join("pairs.json"), dir.join("homographies.json")).unwrap();
    // Scored by landmarks (five or more), and one pair by H below the landmark count.
    let pairs = vec![
        BenchmarkPair {
            name: "a.png".into(),
            first: "first/a.png".into(),
            second: "second/a.png".into(),
            h: None,
            first_points: Some(vec![
                [1.0, 2.0],
                [10.5, 3.0],
                [40.0, 30.0],
                [5.0, 35.0],
                [20.0, 20.0],
            ]),
            second_points: Some(vec![
                [2.0, 2.5],
                [11.0, 3.0],
                [41.0, 31.0],
                [6.0, 35.5],
                [21.0, 20.0],
            ]),
        },
        BenchmarkPair {
            name: "b.png".into(),
            first: "first/b.png".into(),
            second: "second/b.png".into(),
            h: Some([[1.0, 0.01, 2.0], [0.0, 0.98, -1.0], [1e-4, 0.0, 1.0]]),
            first_points: Some(vec![[3.0, 3.0]]),
            second_points: Some(vec![[4.0, 3.5]]),
        },
    ];
    let text = serde_json::to_string_pretty(&pairs).unwrap();
    std::fs::write(dir.join("landmarks.json"), text + "\n").unwrap();
}

#[test]
#[ignore = "writes the seed corpus"]
fn resolved_configs() {
    // Resolved configs spell out every key, so mutations reach every field.
    let configs = xpoint_fuzz::crate_dir().join("../../configs");
    let dir = corpus("config");
    for (src, name) in [
        ("default.yaml", "resolved-default.yaml"),
        ("xpoint-cnn.yaml", "resolved-xpoint-cnn.yaml"),
        ("visir-train/xpoint-visir.yaml", "resolved-visir-train.yaml"),
    ] {
        let cfg = ExperimentConfig::from_file(configs.join(src)).unwrap();
        std::fs::write(dir.join(name), cfg.to_yaml().unwrap()).unwrap();
    }
}
