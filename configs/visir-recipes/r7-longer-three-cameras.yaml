# Recipe r7 (docs/training.md): r6's recipe (three cameras from the base model) run four times as
# long, 4000 steps with the cosine schedule over all of them. Run with:
#   xpoint train --config configs/visir-recipes/r7-longer-three-cameras.yaml --labels runs/r5/labels.jsonl \
#     --data DATA --exclude BENCH --init base.safetensors --out runs/r7
# where DATA, the labels and base.safetensors are those of r6-more-cameras-from-base.yaml.
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
train:
  steps: 4000
  batch_size: 8
  crop: [128, 128]
  lr: 1.0e-4
  lr_schedule: { type: cosine, min_lr: 1.0e-5 }
  warmup_steps: 50
  checkpoint_every: 200
  keep_checkpoints: 20
  validation_fraction: 0.1
  validate_every: 500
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
