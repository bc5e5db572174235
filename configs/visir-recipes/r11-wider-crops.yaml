# Recipe r11 (docs/training.md): r9 on 256×384 crops (batch 4), RoadScene's aspect, so that
# the descriptor loss sees 32×48 cells per crop (r9: 32×32); fine-tuned from the base model
# (the CPU preset, configs/visir-train) for 1000 steps on r1's RIFT2 labels. Run with:
#   xpoint train --config configs/visir-recipes/r11-wider-crops.yaml --labels runs/r1/labels.jsonl \
#     --data ../shared/data/roadscene/train --exclude BENCH --init BASE.safetensors --out runs/r11
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
train:
  steps: 1000
  batch_size: 4
  crop: [256, 384]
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
  seed: 1
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 3.0 }
  guided: { radius_px: 8, rounds: 3 }
