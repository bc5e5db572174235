#![allow(clippy::unwrap_used)]
use candle_core::{Device, Tensor, Var};

use super::*;
use crate::ops::pad::reflection_pad2d;
use crate::ops::pool::max_pool2d;

fn tensor(dims: &[usize], a: usize, b: usize) -> Tensor {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|i| ((i * a) % b) as f32 / (b as f32 / 2.0) - 1.0)
        .collect();
    Tensor::from_vec(v, dims, &Device::Cpu).unwrap()
}

fn batch_norm(o: usize) -> BatchNorm2d {
    BatchNorm2d::new(
        tensor(&[o], 7, 5).affine(1.0, 1.5).unwrap(),
        tensor(&[o], 3, 7),
        Var::from_tensor(&tensor(&[o], 5, 9)).unwrap(),
        Var::from_tensor(&tensor(&[o], 11, 13).affine(0.25, 1.0).unwrap()).unwrap(),
        1e-5,
        0.1,
    )
    .unwrap()
}

/// The same unit with the separate eval-mode layers.
fn unfused(x: &Tensor, conv: &Conv2d, reflect: usize, post: Post<'_>, pool: bool) -> Tensor {
    let x = if reflect > 0 {
        reflection_pad2d(x, [reflect; 4]).unwrap()
    } else {
        x.clone()
    };
    let y = conv.forward(&x).unwrap();
    let y = match post {
        Post::Identity => y,
        Post::Relu => y.relu().unwrap(),
        Post::ReluBn(bn) => bn.forward_t(&y.relu().unwrap(), false).unwrap(),
        Post::BnRelu(bn) => bn.forward_t(&y, false).unwrap().relu().unwrap(),
        Post::Bn(bn) => bn.forward_t(&y, false).unwrap(),
    };
    if pool {
        max_pool2d(&y, 2, 2, 0).unwrap()
    } else {
        y
    }
}

#[test]
fn fused_units_match_the_separate_layers_on_both_paths() {
    // 4 input channels take the direct path, 16 and 24 the Winograd one.
    for (n, (c, o, h, w)) in [(4, 6, 9, 11), (16, 8, 10, 7), (24, 5, 13, 16)]
        .into_iter()
        .enumerate()
    {
        let bn = batch_norm(o);
        let x = tensor(&[2, c, h, w], 37, 101);
        for reflect in [0, 1] {
            let conv = Conv2d::new(
                tensor(&[o, c, 3, 3], 53, 89).affine(0.5, 0.0).unwrap(),
                Some(tensor(&[o], 3, 11)),
                1 - reflect,
                1,
            )
            .unwrap();
            let posts = [
                Post::Identity,
                Post::Relu,
                Post::ReluBn(&bn),
                Post::BnRelu(&bn),
                Post::Bn(&bn),
            ];
            for (p, post) in posts.into_iter().enumerate() {
                for pool in [false, true] {
                    let want = unfused(&x, &conv, reflect, post, pool);
                    let got = conv_block_eval_pooled(&x, &conv, reflect, post, pool).unwrap();
                    assert_eq!(got.dims(), want.dims());
                    let d = (got - want)
                        .unwrap()
                        .abs()
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .max(0)
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap();
                    assert!(
                        d < 1e-4,
                        "case {n}, reflect {reflect}, post {p}, pool {pool}: {d}"
                    );
                }
            }
        }
    }
}
