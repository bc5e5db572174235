# Recipe r3 (docs/training.md): a self-training round. Labels from r2 (the shipped model,
# configs/visir-recipes/r3-labels.yaml: its soft probability maps under 5 views of homographic
# adaptation) on RoadScene's training pairs and VIFB's 21 pairs, then r2's recipe again from
# r2's weights. Run with (DATA: a folder holding both sets' vis/ and ir/ files):
#   xpoint label --config configs/visir-recipes/r3-labels.yaml --data DATA --exclude BENCH --out runs/r3/labels.jsonl
#   xpoint train --config configs/visir-recipes/r3-self-training.yaml --labels runs/r3/labels.jsonl \
#     --data DATA --exclude BENCH --init weights/xpoint-visir.safetensors --out runs/r3
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
train:
  steps: 1000
  batch_size: 8
  crop: [128, 128]
  lr: 1.0e-4
  lr_schedule: { type: cosine, min_lr: 1.0e-5 }
  warmup_steps: 50
  checkpoint_every: 100
  keep_checkpoints: 20
  validation_fraction: 0.1
  validate_every: 250
  homographies:
    max_angle: 0.26
    scaling_amplitude: 0.15
    perspective_amplitude_x: 0.1
    perspective_amplitude_y: 0.1
    patch_ratio: 1.0
    translation_overflow: 0.05
  seed: 3
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 3.0 }
  guided: { radius_px: 8, rounds: 3 }
