# Ablation row XP4 (spec §8): Gaussian-product labels from SURF, Swin-T encoder, no homography head.
# The paper does not record which Gaussian smoothing it used; this is the 3×3 kernel with
# reflection padding of the export code (spec §8).
# Run all rows with: xpoint ablate configs/ablation --data DIR --out RUNS --preset small|paper
labels:
  detector: { type: surf, hessian_threshold: 1500.0, fallback_threshold: 300.0, truncate_input: true }
  acceptance: { type: gaussian_product, kernel_size: 3 }
model:
  # The paper starts from ImageNet SwinV2-T (tiny256-w8) weights: name them with
  # `pretrained: FILE` when you have them; without, the encoder starts from random weights.
  encoder: { type: swin_v2 }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true, assignment: hard, dustbin_weight: 1.0 }
    descriptor: { type: dense, dim: 256 }
train: { lr: 1.0e-4, batch_size: 16, epochs: 3000 }
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
# Measured as the reference benchmark measures (spec §7.5; docs/evaluation.md).
eval: { protocol: reference }
