# The learned pipeline for visible/infrared pairs: the CNN model of the CPU preset
# (configs/visir-train/xpoint-visir.yaml: RIFT2 pseudo labels on RoadScene's training pairs),
# fine-tuned for whole-image registration on 256×384 crops (configs/visir-recipes/r11-wider-crops.yaml), with
# guided matching after the first estimate; weights shipped in weights/. Run with:
#   xpoint register A B --out DIR --config configs/xpoint-visir.yaml
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
infer:
  detector: { type: learned, weights: ../weights/xpoint-visir.safetensors, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 3.0 }
  guided: { radius_px: 8, rounds: 3 }
