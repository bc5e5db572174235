# A hybrid of the learned and the classical pipeline for visible/infrared pairs: the shipped
# learned model's matches and RIFT2's matches pooled before one MAGSAC++ estimate, then
# guided matching in both branches. It registers a pair when either pipeline finds enough
# inliers, and more precisely when both do (docs/training.md). Run with:
#   xpoint register A B --out DIR --config configs/xpoint-visir-hybrid.yaml
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
infer:
  detector: { type: learned, weights: ../weights/xpoint-visir.safetensors, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  pool:
    - detector: { type: rift2 }
      matcher: { type: mnn }
  rejector: { type: magsac, threshold: 3.0 }
  guided: { radius_px: 8, rounds: 3 }
