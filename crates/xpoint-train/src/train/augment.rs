//! Photometric augmentation (fidelity §6.2 step 5), on gray images in `[0, 1]`: the reference's
//! six primitives, applied in a random order.

use crate::config::PhotometricConfig;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Image, Result};

/// Applies every primitive once, in a random order, to `img` (gray).
pub fn photometric(img: &mut Image, cfg: &PhotometricConfig, rng: &mut ChaCha8Rng) -> Result<()> {
    let mut order = [0u8, 1, 2, 3, 4, 5];
    order.shuffle(rng);
    let (w, h) = (img.width(), img.height());
    for op in order {
        let d = img.data_mut();
        match op {
            0 => {
                let delta = rng.random_range(-cfg.brightness..=cfg.brightness) as f32;
                d.iter_mut().for_each(|v| *v = (*v + delta).clamp(0.0, 1.0));
            }
            1 => {
                let s = rng.random_range(cfg.contrast[0]..=cfg.contrast[1]) as f32;
                let mean = d.iter().sum::<f32>() / d.len().max(1) as f32;
                d.iter_mut()
                    .for_each(|v| *v = ((*v - mean) * s + mean).clamp(0.0, 1.0));
            }
            2 => {
                let p = rng.random_range(0.0..=cfg.speckle) as f32;
                for v in d.iter_mut() {
                    let u: f32 = rng.random();
                    if u < p {
                        *v = 0.0;
                    } else if u > 1.0 - p {
                        *v = 1.0;
                    }
                }
            }
            3 => {
                let sigma = rng.random_range(0.0..=cfg.gaussian_noise);
                for v in d.iter_mut() {
                    *v = (*v + (normal(rng) * sigma) as f32).clamp(0.0, 1.0);
                }
            }
            4 => shade(d, w, h, cfg, rng),
            _ => motion_blur(d, w, h, cfg.motion_blur_max_kernel, rng),
        }
    }
    Ok(())
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    xpoint_nn::box_muller(u1, u2)[0]
}

/// Darkens or lightens blurred random ellipses: `img·(1 − t·mask)`.
fn shade(d: &mut [f32], w: usize, h: usize, cfg: &PhotometricConfig, rng: &mut ChaCha8Rng) {
    let min_dim = w.min(h) as f64 / 4.0;
    let mut mask = vec![0f32; w * h];
    for _ in 0..cfg.shade_ellipses {
        let ax = (rng.random::<f64>() * min_dim).max(min_dim / 5.0);
        let ay = (rng.random::<f64>() * min_dim).max(min_dim / 5.0);
        let r = ax.max(ay);
        let (cx, cy) = (
            rng.random_range(r..(w as f64 - r).max(r + 1.0)),
            rng.random_range(r..(h as f64 - r).max(r + 1.0)),
        );
        let angle = rng.random::<f64>() * std::f64::consts::FRAC_PI_2;
        let (s, c) = angle.sin_cos();
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
                if (u / ax).powi(2) + (v / ay).powi(2) <= 1.0 {
                    mask[y * w + x] = 1.0;
                }
            }
        }
    }
    let t = rng.random_range(cfg.shade_transparency[0]..=cfg.shade_transparency[1]) as f32;
    let (lo, hi) = (
        cfg.shade_kernel[0],
        cfg.shade_kernel[1].max(cfg.shade_kernel[0] + 1),
    );
    let k = rng.random_range(lo..hi) | 1;
    // OpenCV's sigma for a kernel size with sigma 0.
    let sigma = 0.3 * ((k as f64 - 1.0) * 0.5 - 1.0) + 0.8;
    let mask = gaussian_blur(&mask, w, h, k, sigma);
    for (v, m) in d.iter_mut().zip(mask) {
        *v = (*v * (1.0 - t * m)).clamp(0.0, 1.0);
    }
}

fn gaussian_blur(src: &[f32], w: usize, h: usize, k: usize, sigma: f64) -> Vec<f32> {
    let r = (k / 2) as isize;
    let kern: Vec<f32> = (-r..=r)
        .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let norm: f32 = kern.iter().sum();
    let kern: Vec<f32> = kern.iter().map(|v| v / norm).collect();
    // Reflect-101 borders, as OpenCV's default.
    let idx = |i: isize, n: usize| -> usize {
        let n = n as isize;
        if n == 1 {
            return 0;
        }
        let p = 2 * (n - 1);
        let m = i.rem_euclid(p);
        (if m >= n { p - m } else { m }) as usize
    };
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = kern
                .iter()
                .enumerate()
                .map(|(j, kv)| kv * src[y * w + idx(x as isize + j as isize - r, w)])
                .sum();
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = kern
                .iter()
                .enumerate()
                .map(|(j, kv)| kv * tmp[idx(y as isize + j as isize - r, h) * w + x])
                .sum();
        }
    }
    out
}

/// A Gaussian-weighted line kernel (horizontal, vertical or either diagonal) of odd size up to
/// `max_kernel`.
fn motion_blur(d: &mut [f32], w: usize, h: usize, max_kernel: usize, rng: &mut ChaCha8Rng) {
    let mode = rng.random_range(0..4u8);
    let k = rng.random_range(0..(max_kernel + 1).div_ceil(2).max(1)) * 2 + 1;
    if k == 1 {
        return;
    }
    let c = (k / 2) as isize;
    let var = (k * k) as f64 / 16.0;
    let mut kern = vec![0f64; k * k];
    for i in 0..k {
        let (r, col) = match mode {
            0 => (c as usize, i),
            1 => (i, c as usize),
            2 => (i, i),
            _ => (k - 1 - i, i),
        };
        let (dr, dc) = (r as f64 - c as f64, col as f64 - c as f64);
        kern[r * k + col] = (-(dr * dr + dc * dc) / (2.0 * var)).exp();
    }
    let s: f64 = kern.iter().sum();
    let src = d.to_vec();
    let at = |x: isize, y: isize| -> f32 {
        let cl = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
        src[cl(y, h) * w + cl(x, w)]
    };
    for y in 0..h as isize {
        for x in 0..w as isize {
            let mut acc = 0f64;
            for (i, kv) in kern.iter().enumerate().filter(|(_, v)| **v != 0.0) {
                let (dy, dx) = ((i / k) as isize - c, (i % k) as isize - c);
                acc += kv * f64::from(at(x + dx, y + dy));
            }
            d[y as usize * w + x as usize] = (acc / s) as f32;
        }
    }
}
