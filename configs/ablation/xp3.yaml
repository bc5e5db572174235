# Ablation row XP3 (spec §8): proposed-windowing labels from RIFT2, CNN encoder, no homography head.
# Run all rows with: xpoint ablate configs/ablation --data DIR --out RUNS --preset small|paper
labels:
  detector: { type: rift2, python_compat: true }
  acceptance: { type: proposed_window, window_size: 5 }
model:
  encoder: { type: cnn, channels: [1, 64, 64, 128, 128], reflection_pad: true }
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
