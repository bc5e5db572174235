# Ablation row XPoint (spec §8): the shipped XPoint-EXP1 model. Proposed-windowing labels from
# RIFT2, VMamba-T encoder (depths 2-2-2-2), soft-assignment detector loss with dustbin weight
# 0.025, RegNet homography head. The paper starts the encoder from pretrained VMamba-T weights:
# name them with `pretrained: FILE` when you have them.
# Run all rows with: xpoint ablate configs/ablation --data DIR --out RUNS --preset small|paper
labels:
  detector: { type: rift2, python_compat: true }
  acceptance: { type: proposed_window, window_size: 5 }
model:
  encoder: { type: vmamba, depths: [2, 2, 2, 2] }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true, assignment: soft, dustbin_weight: 0.025 }
    descriptor: { type: dense, dim: 256 }
    homography: { type: cost_volume }
train: { lr: 1.0e-4, batch_size: 16, epochs: 3000 }
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
# Measured as the reference benchmark measures (spec §7.5; docs/evaluation.md).
eval: { protocol: reference }
