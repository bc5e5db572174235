#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use super::*;
use candle_core::{Device, Var};
use xpoint_core::testutil::shared_dir;
use xpoint_nn::gradcheck::check_gradient;

use xpoint_nn::testutil::max_abs;

fn max_of(a: &Tensor) -> f32 {
    a.abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

type Scan =
    fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor, &Tensor, &Tensor, bool) -> Result<Tensor>;

/// Runs `scan` on the seven inputs (as variables) and returns `y` and the seven gradients of
/// `Σ y ⊙ w`.
fn run(scan: Scan, inputs: &[Tensor; 7], w: &Tensor, softplus: bool) -> (Tensor, Vec<Tensor>) {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(t).unwrap())
        .collect();
    let t: Vec<&Tensor> = vars.iter().map(|v| v.as_tensor()).collect();
    let y = scan(t[0], t[1], t[2], t[3], t[4], t[5], t[6], softplus).unwrap();
    let g = (&y * w).unwrap().sum_all().unwrap().backward().unwrap();
    let grads = t.iter().map(|v| g.get(v).unwrap().clone()).collect();
    (y, grads)
}

/// Random inputs in the fixture's distribution.
fn random_inputs(batch: usize, k: usize, d: usize, n: usize, l: usize) -> [Tensor; 7] {
    let kd = k * d;
    // Each draw its own seed, from one per call of this function.
    let seed = std::cell::Cell::new((batch * 1000 + k * 100 + d * 10 + n + l * 7) as u64 * 16);
    let r = |s: f32, shape: &[usize]| {
        seed.set(seed.get() + 1);
        xpoint_nn::seeded_normal(seed.get(), 0f32, s, shape).unwrap()
    };
    [
        r(1.0, &[batch, kd, l]),
        r(0.5, &[batch, kd, l]),
        r(0.5, &[kd, n]).exp().unwrap().neg().unwrap(),
        r(1.0, &[batch, k, n, l]),
        r(1.0, &[batch, k, n, l]),
        r(1.0, &[kd]),
        (r(0.5, &[kd]) - 1.0).unwrap(),
    ]
}

const NAMES: [&str; 7] = ["u", "delta", "A", "B", "C", "D", "delta_bias"];

fn load_fixture() -> Option<HashMap<String, Tensor>> {
    let dir = shared_dir("selective_scan fixtures")?;
    let path = dir.join("fixtures/networks/selective_scan/io.safetensors");
    Some(candle_core::safetensors::load(path, &Device::Cpu).unwrap())
}

#[test]
fn matches_the_pytorch_fixture() {
    let Some(io) = load_fixture() else { return };
    let get = |k: &str| io.get(k).unwrap_or_else(|| panic!("missing {k}")).clone();
    let inputs = NAMES.map(|n| get(&format!("input.{n}")));
    let (y, grads) = run(selective_scan, &inputs, &get("input.w"), true);
    let dy = max_abs(&y, &get("output.y"));
    eprintln!("selective_scan fixture: y max |Δ| {dy:e}");
    assert!(dy <= 1e-5 * max_of(&y).max(1.0), "y |Δ| {dy}");
    for (name, g) in NAMES.iter().zip(&grads) {
        let want = get(&format!("grad.{name}"));
        let d = max_abs(g, &want);
        eprintln!(
            "selective_scan fixture: grad.{name} max |Δ| {d:e} (max |g| {})",
            max_of(&want)
        );
        assert!(d <= 1e-4 * max_of(&want).max(1.0), "grad.{name} |Δ| {d}");
    }
}

#[test]
fn cross_scan_and_merge_match_the_fixture() {
    let Some(io) = load_fixture() else { return };
    let get = |k: &str| io.get(k).unwrap_or_else(|| panic!("missing {k}")).clone();
    assert_eq!(
        max_abs(&cross_scan(&get("cross.x")).unwrap(), &get("cross.scan")),
        0.0
    );
    let cl = cross_scan_channel_last(&get("cross.x_channel_last")).unwrap();
    assert_eq!(max_abs(&cl, &get("cross.scan_channel_last")), 0.0);
    let merged = cross_merge(&get("cross.merge_in")).unwrap();
    let dm = max_abs(&merged, &get("cross.merge_out"));
    eprintln!("cross_merge fixture: max |Δ| {dm:e}");
    assert!(dm <= 1e-6);
    // The channel-last merge is the same map on permuted axes.
    let m_in = get("cross.merge_in").permute((0, 3, 4, 1, 2)).unwrap();
    let m_cl = cross_merge_channel_last(&m_in).unwrap();
    let want = get("cross.merge_out").transpose(1, 2).unwrap();
    assert!(max_abs(&m_cl, &want) <= 1e-6);
}

#[test]
fn cross_scan_and_merge_are_differentiable() {
    let x = xpoint_nn::seeded_normal(2, 0f32, 1., (2, 3, 3, 4)).unwrap();
    check_gradient(cross_scan, &x, 1e-2, 1e-3).unwrap();
    check_gradient(cross_scan_channel_last, &x, 1e-2, 1e-3).unwrap();
    let y = xpoint_nn::seeded_normal(3, 0f32, 1., (1, 4, 2, 3, 2)).unwrap();
    check_gradient(cross_merge, &y, 1e-2, 1e-3).unwrap();
    let y = xpoint_nn::seeded_normal(4, 0f32, 1., (1, 3, 2, 4, 2)).unwrap();
    check_gradient(cross_merge_channel_last, &y, 1e-2, 1e-3).unwrap();
    // Merging a scan visits every position once per direction.
    let x = xpoint_nn::seeded_normal(5, 0f32, 1., (1, 2, 3, 5)).unwrap();
    let s = cross_scan(&x).unwrap().reshape((1, 4, 2, 3, 5)).unwrap();
    let back = cross_merge(&s).unwrap().reshape((1, 2, 3, 5)).unwrap();
    assert!(max_abs(&back, &(&x * 4.0).unwrap()) < 1e-6);
    assert!(cross_merge(&x.unsqueeze(0).unwrap()).is_err());
}

#[test]
fn cross_kernels_match_the_indexed_maps_and_their_gradients() {
    use super::cross::{cross_merge_indexed, cross_scan_indexed};
    // Non-square grids, so that a swapped height and width cannot pass; one 1×1 grid.
    for (seed, (b, c, h, w)) in [(2, 3, 3, 5), (1, 4, 6, 2), (1, 1, 1, 1)]
        .into_iter()
        .enumerate()
    {
        let seed = 10 * seed as u64;
        let x = xpoint_nn::random::normal_var(seed, 0.0, 1.0, (b, c, h, w));
        let gs = xpoint_nn::seeded_normal(seed + 1, 0f32, 1., (b, 4, c, h * w)).unwrap();
        let fast = cross_scan(&x).unwrap();
        let slow = cross_scan_indexed(&x).unwrap();
        assert_eq!(max_abs(&fast, &slow), 0.0);
        let gf = (fast * &gs).unwrap().sum_all().unwrap().backward().unwrap();
        let gl = (slow * &gs).unwrap().sum_all().unwrap().backward().unwrap();
        let (gf, gl) = (gf.get(&x).unwrap(), gl.get(&x).unwrap());
        assert!(max_abs(gf, gl) <= 1e-6, "scan gradient {}", max_abs(gf, gl));

        let y = xpoint_nn::random::normal_var(seed + 2, 0.0, 1.0, (b, 4, c, h, w));
        let gm = xpoint_nn::seeded_normal(seed + 3, 0f32, 1., (b, c, h * w)).unwrap();
        let fast = cross_merge(&y).unwrap();
        let slow = cross_merge_indexed(&y).unwrap();
        assert!(
            max_abs(&fast, &slow) <= 1e-6,
            "merge {}",
            max_abs(&fast, &slow)
        );
        let gf = (fast * &gm).unwrap().sum_all().unwrap().backward().unwrap();
        let gl = (slow * &gm).unwrap().sum_all().unwrap().backward().unwrap();
        assert_eq!(max_abs(gf.get(&y).unwrap(), gl.get(&y).unwrap()), 0.0);
    }
    // A strided view goes through the kernel too.
    let x = xpoint_nn::seeded_normal(7, 0f32, 1., (1, 5, 2, 3)).unwrap();
    let t = x.transpose(2, 3).unwrap();
    let want = cross_scan_indexed(&t.contiguous().unwrap()).unwrap();
    assert_eq!(max_abs(&cross_scan(&t).unwrap(), &want), 0.0);
}

#[test]
fn kernel_matches_reference_forward_and_every_gradient() {
    for (softplus, n) in [(true, 1), (true, 3), (false, 2)] {
        let mut inputs = random_inputs(2, 4, 3, n, 23);
        if !softplus {
            // Keep Δ positive without the softplus.
            inputs[1] = inputs[1].abs().unwrap();
            inputs[6] = inputs[6].abs().unwrap();
        }
        let w = xpoint_nn::seeded_normal(6, 0f32, 1., (2, 12, 23)).unwrap();
        let (y1, g1) = run(selective_scan, &inputs, &w, softplus);
        let (y2, g2) = run(selective_scan_reference, &inputs, &w, softplus);
        let dy = max_abs(&y1, &y2);
        assert!(dy <= 1e-5 * max_of(&y2).max(1.0), "y |Δ| {dy}");
        for ((name, a), b) in NAMES.iter().zip(&g1).zip(&g2) {
            let d = max_abs(a, b);
            assert!(
                d <= 1e-4 * max_of(b).max(1.0),
                "softplus {softplus}, N {n}: grad {name} |Δ| {d}"
            );
        }
    }
}

#[test]
fn gradients_match_finite_differences() {
    let inputs = random_inputs(1, 2, 2, 2, 5);
    for i in 0..7 {
        let f = |t: &Tensor| {
            let mut all: Vec<Tensor> = inputs.to_vec();
            all[i] = t.clone();
            selective_scan(
                &all[0], &all[1], &all[2], &all[3], &all[4], &all[5], &all[6], true,
            )
        };
        check_gradient(f, &inputs[i], 1e-2, 5e-3).unwrap_or_else(|e| panic!("{}: {e}", NAMES[i]));
    }
}

#[test]
fn rejects_mismatched_shapes() {
    let inputs = random_inputs(1, 2, 2, 1, 4);
    let [u, delta, a, b, c, d, bias] = &inputs;
    let bad_b = b.narrow(3, 0, 3).unwrap();
    assert!(selective_scan(u, delta, a, &bad_b, c, d, bias, true).is_err());
    let bad_d = d.narrow(0, 0, 3).unwrap();
    assert!(selective_scan(u, delta, a, b, c, &bad_d, bias, true).is_err());
    let odd = Tensor::zeros((1, 3, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(selective_scan(&odd, &odd, a, b, c, d, bias, true).is_err());
}

#[test]
fn an_empty_state_or_sequence_runs_both_ways() {
    let w = |shape: &[usize]| xpoint_nn::seeded_normal(9, 0f32, 1., shape).unwrap();
    // N = 0: no state, so y = D·u, and u's gradient is D·w.
    let inputs = random_inputs(1, 2, 2, 0, 5);
    let (y, grads) = run(selective_scan, &inputs, &w(&[1, 4, 5]), true);
    let d = inputs[5].reshape((1, 4, 1)).unwrap();
    assert!(max_abs(&y, &inputs[0].broadcast_mul(&d).unwrap()) < 1e-6);
    assert!(max_abs(&grads[0], &w(&[1, 4, 5]).broadcast_mul(&d).unwrap()) < 1e-6);
    // L = 0: empty output and gradients.
    let (y, grads) = run(
        selective_scan,
        &random_inputs(1, 2, 2, 1, 0),
        &w(&[1, 4, 0]),
        true,
    );
    assert_eq!(y.dims(), &[1, 4, 0]);
    assert_eq!(grads[3].dims(), &[1, 2, 1, 0]);
}

#[test]
fn non_f32_inputs_take_the_reference_path() {
    let inputs = random_inputs(1, 2, 2, 1, 6);
    let f64s: Vec<Tensor> = inputs
        .iter()
        .map(|t| t.to_dtype(candle_core::DType::F64).unwrap())
        .collect();
    let y64 = selective_scan(
        &f64s[0], &f64s[1], &f64s[2], &f64s[3], &f64s[4], &f64s[5], &f64s[6], true,
    )
    .unwrap();
    let [u, delta, a, b, c, d, bias] = &inputs;
    let y = selective_scan(u, delta, a, b, c, d, bias, true).unwrap();
    let y64 = y64.to_dtype(candle_core::DType::F32).unwrap();
    assert!(max_abs(&y, &y64) < 1e-5);
}
