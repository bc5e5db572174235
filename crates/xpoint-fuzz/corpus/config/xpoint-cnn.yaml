# The reference's CNN model (the Base and XP1–XP3 rows of the ablation): the MultiPoint /
# SuperPoint VGG encoder, the 65-class interest-point head and the 256-D descriptor head, with
# the reference's inference defaults (threshold 0.015, NMS box 8, mutual nearest neighbours,
# MAGSAC++). Keypoints are written as (x, y). Run with a checkpoint:
#   xpoint register A B --out DIR --config configs/xpoint-cnn.yaml --weights W.safetensors
# (a reference `.pth` converts with `xpoint convert`).
model:
  encoder: { type: cnn, channels: [1, 64, 64, 128, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 3.0 }
