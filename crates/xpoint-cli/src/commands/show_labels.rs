//! `xpoint show-labels --labels LABELS --data DIR --pair NAME --out PNG`: one pair's labels
//! drawn on both images, side by side (first modality left).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use xpoint_core::Image;
use xpoint_train::data::open_pairs;
use xpoint_train::labels::{read_labels, recorded_modalities};

/// Arguments of `xpoint show-labels`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The label file written by `xpoint label`, or one in the reference's label HDF5 layout.
    #[arg(long)]
    pub labels: PathBuf,
    /// The dataset the labels were made from.
    #[arg(long)]
    pub data: PathBuf,
    /// The pair's name (file name with extension, or HDF5 group).
    #[arg(long)]
    pub pair: String,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

const COLOURS: [[f32; 3]; 2] = [[0.1, 0.95, 0.2], [1.0, 0.25, 0.9]];

/// Draws and writes the picture.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let set = read_labels(&args.labels)?;
    let labels = set.get(&args.pair).with_context(|| {
        format!(
            "{} has no labels for pair {:?}",
            args.labels.display(),
            args.pair
        )
    })?;
    let dataset = open_pairs(&args.data, recorded_modalities(&args.labels, &set))?;
    let pair = dataset.load(&args.pair)?;
    // The reference's label files do not store the size (0 × 0).
    let known = labels.width > 0;
    if known && (pair.first.width(), pair.first.height()) != (labels.width, labels.height) {
        anyhow::bail!(
            "pair {} is {}x{} but its labels were made on {}x{}",
            args.pair,
            pair.first.width(),
            pair.first.height(),
            labels.width,
            labels.height
        );
    }
    let canvas = side_by_side(&pair.first, &pair.second, &[&labels.first, &labels.second])?;
    canvas.save_png(&args.out)?;
    eprintln!(
        "{}: {} + {} labels -> {}",
        args.pair,
        labels.first.len(),
        labels.second.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn side_by_side(a: &Image, b: &Image, points: &[&Vec<[u32; 2]>; 2]) -> xpoint_core::Result<Image> {
    let (a, b) = (a.to_rgb(), b.to_rgb());
    let width = a.width() + b.width();
    let height = a.height().max(b.height());
    let mut data = vec![0.0f32; width * height * 3];
    for (img, x0) in [(&a, 0usize), (&b, a.width())] {
        for y in 0..img.height() {
            let row = &img.data()[y * img.width() * 3..(y + 1) * img.width() * 3];
            let start = (y * width + x0) * 3;
            data[start..start + row.len()].copy_from_slice(row);
        }
    }
    for (side, (pts, x0)) in points.iter().zip([0usize, a.width()]).enumerate() {
        for &[x, y] in pts.iter() {
            mark(
                &mut data,
                width,
                height,
                x as i64 + x0 as i64,
                y as i64,
                COLOURS[side],
            );
        }
    }
    Image::new(width, height, 3, data)
}

/// A small ring, so that the pixel under the label stays visible.
fn mark(data: &mut [f32], width: usize, height: usize, cx: i64, cy: i64, colour: [f32; 3]) {
    for dy in -3i64..=3 {
        for dx in -3i64..=3 {
            let r2 = dx * dx + dy * dy;
            let (x, y) = (cx + dx, cy + dy);
            if !(4..=10).contains(&r2) || x < 0 || y < 0 || x >= width as i64 || y >= height as i64
            {
                continue;
            }
            let i = (y as usize * width + x as usize) * 3;
            data[i..i + 3].copy_from_slice(&colour);
        }
    }
}
