//! `model.hom_head_grad_to_encoder` (fidelity §9 item 2): the homography loss alone reaches
//! the encoder only when the switch is on; its own head learns either way.

use super::*;

fn encoder_and_head_gradients(to_encoder: bool) -> (f32, f32) {
    let yaml = format!(
        "{TINY}  homography: {{ type: cost_volume, channels: [8, 8], hidden: 16, crop: [64, 64] }}\n\
         hom_head_grad_to_encoder: {to_encoder}\n"
    );
    let m = model_of(&yaml, 2);
    let x = xpoint_nn::seeded_uniform(4, 0f32, 1., (2, 1, 64, 64)).unwrap();
    let y = xpoint_nn::seeded_uniform(5, 0f32, 1., (2, 1, 64, 64)).unwrap();
    let target = xpoint_nn::seeded_uniform(6, -0.5f32, 0.5, (2, 8)).unwrap();
    let out = m.forward_pair(&x, &y, Mode::train(0)).unwrap();
    let head = m.homography().unwrap();
    let loss = head
        .loss(out.homography.as_ref().unwrap(), &target)
        .unwrap();
    let grads = loss.backward().unwrap();
    let (mut encoder, mut rest) = (0f32, 0f32);
    for (name, var) in m.store().trainable().unwrap() {
        let Some(g) = grads.get(var.as_tensor()) else {
            continue;
        };
        let s: f32 = g.abs().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(s.is_finite(), "{name}");
        if name.starts_with("encoder") {
            encoder += s;
        } else {
            rest += s;
        }
    }
    (encoder, rest)
}

#[test]
fn the_homography_loss_trains_the_encoder_only_when_asked() {
    let (encoder, head) = encoder_and_head_gradients(false);
    assert_eq!(encoder, 0.0, "detached features still pass a gradient");
    assert!(head > 0.0);
    let (encoder, head) = encoder_and_head_gradients(true);
    assert!(encoder > 0.0, "the switch does not reach the encoder");
    assert!(head > 0.0);
}
