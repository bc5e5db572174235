#![allow(clippy::unwrap_used)]
use super::*;
use xpoint_nn::seeded_uniform;

#[test]
fn mask_separates_regions_of_the_last_window() {
    // 8×8 grid, window 4, shift 2: window 0 is one region, window 3 has four.
    let m = window_mask(8, 8, 4, 2).unwrap();
    assert_eq!(m.dims(), &[4, 16, 16]);
    let v: Vec<Vec<Vec<f32>>> = m.to_vec3().unwrap();
    assert!(v[0].iter().flatten().all(|&x| x == 0.0));
    // Token 0 (region 0,0) and token 3 (row 0, col 3: region 0,1) of window 3.
    assert_eq!(v[3][0][3], -100.0);
    assert_eq!(v[3][0][1], 0.0);
}

/// A block of width 12 (3 heads, window 4) with parameters uniform in `±amplitude`; v2's
/// heads are sharp (logit scales e¹, e³, e⁵), where the mask's magnitude matters.
fn random_block(
    seed: u64,
    v2: bool,
    shifted: bool,
    amplitude: f32,
) -> (xpoint_nn::ParamStore, SwinBlock) {
    random_block_with(seed, v2, shifted, amplitude, 0.0)
}

/// [`random_block`] with stochastic depth `drop_path`.
fn random_block_with(
    seed: u64,
    v2: bool,
    shifted: bool,
    amplitude: f32,
    drop_path: f64,
) -> (xpoint_nn::ParamStore, SwinBlock) {
    let store = xpoint_nn::ParamStore::new(seed);
    let spec = BlockSpec {
        dim: 12,
        heads: 3,
        window: 4,
        mlp_hidden: 24,
        shifted,
        drop_path,
        v2,
    };
    let block = SwinBlock::new(&store.scope("b"), spec).unwrap();
    // The whole pack first: v2's key-bias part then holds values that both paths ignore.
    let packed = store
        .trainable()
        .unwrap()
        .into_iter()
        .find(|(n, _)| n == "b.packed");
    let (_, pack) = packed.expect("the block's pack");
    pack.set(&seeded_uniform(seed, -1f32, 1., pack.dims()).unwrap())
        .unwrap();
    for (i, (name, dims)) in store.trainable_shapes().unwrap().into_iter().enumerate() {
        let r = seeded_uniform(seed * 1000 + i as u64, -amplitude, amplitude, dims).unwrap();
        store.set(&name, &r).unwrap();
    }
    if v2 {
        let ls = Tensor::new(&[[[1.0f32]], [[3.0]], [[5.0]]], &Device::Cpu).unwrap();
        store.set("b.attn.logit_scale", &ls).unwrap();
    }
    (store, block)
}

/// The output `y` and the gradients of `x` and of the store's trainable entries that
/// `keep` names, for the loss `Σ y·r`, named; every one of them must have a gradient.
fn output_and_gradients(
    y: Tensor,
    r: &Tensor,
    x: &candle_core::Var,
    store: &xpoint_nn::ParamStore,
    keep: impl Fn(&str) -> bool,
) -> Vec<(String, Vec<f32>)> {
    let g = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1().unwrap();
    let gx = g.get(x.as_tensor()).expect("x");
    let mut out = vec![
        ("output".to_string(), flat(&y)),
        ("x".to_string(), flat(gx)),
    ];
    let grads = store.named_grads(&g).unwrap();
    let want: Vec<String> = store
        .trainable_shapes()
        .unwrap()
        .into_iter()
        .map(|(n, _)| n)
        .filter(|n| keep(n))
        .collect();
    let got: Vec<&(String, Tensor)> = grads.iter().filter(|(n, _)| keep(n)).collect();
    assert_eq!(
        got.iter().map(|(n, _)| n).collect::<Vec<_>>(),
        want.iter().collect::<Vec<_>>()
    );
    out.extend(got.into_iter().map(|(n, t)| (n.clone(), flat(t))));
    out
}

/// Every named vector of `a` within `2e-5` of its largest magnitude in `b`, the logit
/// scales within `3e-4`. A logit scale's gradient is one sum over every window's `N²`
/// logits, with heavy cancellation, which the composed path adds up in f32: over 900 seeded
/// cases its difference from the op's (partial sums in f64) reached 7.6e-5 of the
/// largest, where every other gradient stayed under 6e-6.
fn assert_all_close(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)], case: &str) {
    assert_eq!(a.len(), b.len());
    for ((name, a), (_, b)) in a.iter().zip(b) {
        let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        let tol = if name.ends_with("logit_scale") {
            3e-4
        } else {
            2e-5
        };
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= tol * scale + 1e-6,
                "{case} {name}[{i}]: {p} vs {q}"
            );
        }
    }
}

/// The fused inference path gives the op-by-op path's output (v1 and v2, plain and shifted
/// windows, batch 2, a non-square grid, random parameters).
#[test]
fn fused_inference_matches_the_op_path() {
    use rand::SeedableRng;
    for v2 in [false, true] {
        for shifted in [false, true] {
            let (_, block) = random_block(3, v2, shifted, 0.8);
            let x = seeded_uniform(2, -1f32, 1., (2, 8, 12, 12)).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let op = block.forward_composed(&x, true, &mut rng).unwrap();
            let fused = block.forward(&x, false, &mut rng).unwrap();
            let d = (op - fused).unwrap().abs().unwrap().max_all().unwrap();
            let d = d.to_scalar::<f32>().unwrap();
            assert!(d < 1e-5, "v2 {v2}, shifted {shifted}: max |Δ| {d}");
        }
    }
}

/// The fused training op against the composed candle ops: the output and every gradient
/// (input, qkv and projection weights and biases, logit scale, position bias), for v1 and
/// v2, plain and shifted windows, and a grid that needs padding.
#[test]
fn fused_window_attention_matches_the_composed_path_and_its_gradients() {
    for v2 in [false, true] {
        for (shifted, (h, w)) in [(false, (8, 12)), (true, (8, 12)), (true, (7, 10))] {
            let (store, block) = random_block(5, v2, shifted, 0.6);
            let x = candle_core::Var::from_tensor(
                &seeded_uniform(3, -1f32, 1., (2, h, w, 12)).unwrap(),
            )
            .unwrap();
            let r = seeded_uniform(4, -1f32, 1., (2, h, w, 12)).unwrap();
            let run = |fused: bool| {
                let y = if fused {
                    block.window_attention_fused(x.as_tensor())
                } else {
                    block.window_attention_composed(x.as_tensor())
                }
                .unwrap();
                output_and_gradients(y, &r, &x, &store, |n| n.contains("attn"))
            };
            let case = format!("v2 {v2} shifted {shifted} {h}×{w}");
            assert_all_close(&run(true), &run(false), &case);
        }
    }
}

/// The one-op training path against the composed ops: the output and the gradients of the
/// input and of every parameter, for v1 and v2, plain and shifted windows, with stochastic
/// depth (both paths draw the same factors from the same seed; batch 4 at rate 0.4 drops
/// some samples and keeps others).
#[test]
fn block_op_matches_the_composed_block_and_its_gradients() {
    use rand::SeedableRng;
    for v2 in [false, true] {
        for shifted in [false, true] {
            let (store, block) = random_block_with(9, v2, shifted, 0.5, 0.4);
            let x = candle_core::Var::from_tensor(
                &seeded_uniform(5, -1f32, 1., (4, 8, 12, 12)).unwrap(),
            )
            .unwrap();
            let r = seeded_uniform(6, -1f32, 1., (4, 8, 12, 12)).unwrap();
            let run = |op: bool| {
                let mut rng = ChaCha8Rng::seed_from_u64(11);
                let y = if op {
                    block.forward_op(x.as_tensor(), &mut rng)
                } else {
                    block.forward_composed(x.as_tensor(), true, &mut rng)
                }
                .unwrap();
                output_and_gradients(y, &r, &x, &store, |_| true)
            };
            let case = format!("v2 {v2} shifted {shifted}");
            assert_all_close(&run(true), &run(false), &case);
        }
    }
}

#[test]
fn partition_round_trips() {
    let x = Tensor::arange(0f32, 2. * 8. * 12. * 3., &Device::Cpu)
        .unwrap()
        .reshape((2, 8, 12, 3))
        .unwrap();
    let p = partition(&x, 4).unwrap();
    assert_eq!(p.dims(), &[12, 16, 3]);
    let back = reverse(&p, 4, 2, 8, 12).unwrap();
    let d = (back - x).unwrap().abs().unwrap().sum_all().unwrap();
    assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
}
