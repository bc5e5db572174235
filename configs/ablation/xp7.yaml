# Ablation row XP7 (spec §8): proposed-windowing labels from RIFT2, Swin-T encoder, with homography head.
# Run all rows with: xpoint ablate configs/ablation --data DIR --out RUNS --preset small|paper
labels:
  detector: { type: rift2, python_compat: true }
  acceptance: { type: proposed_window, window_size: 5 }
model:
  # The paper starts from ImageNet SwinV2-T (tiny256-w8) weights: name them with
  # `pretrained: FILE` when you have them; without, the encoder starts from random weights.
  encoder: { type: swin_v2 }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true, assignment: hard, dustbin_weight: 1.0 }
    descriptor: { type: dense, dim: 256 }
    homography: { type: cost_volume }
train: { lr: 1.0e-4, batch_size: 16, epochs: 3000 }
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
# Measured as the reference benchmark measures (spec §7.5; docs/evaluation.md).
eval: { protocol: reference }
