# The CPU training preset for visible/infrared pairs: the reference's CNN model (VGG encoder
# in the reference's narrower channel_version 1 widths, 65-class interest-point head, 256-D
# descriptors) trained from scratch on RoadScene's training pairs with RIFT2 pseudo labels
# (proposed windowing, the shipped export settings). Sized to converge in about an hour on two
# cores: 128² crops, batch 8, 2400 steps (1.4 s each) at the paper's learning rate with a
# cosine decay; a tenth of the training pairs is held out for the validation loss, which stops
# falling after about 1400 steps. Labels and training resume where they stopped. Run with:
#   xpoint ablate configs/visir-train --data ../shared/data/roadscene/train --out runs/visir --preset paper
# which holds out 20 % of the pairs and compares the result with the classical default on them.
labels:
  detector: { type: rift2, python_compat: true }
  acceptance: { type: proposed_window }
  num_homographies: 10
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
train:
  steps: 2400
  batch_size: 8
  crop: [128, 128]
  lr: 1.0e-3
  lr_schedule: { type: cosine, min_lr: 1.0e-5 }
  warmup_steps: 50
  checkpoint_every: 100
  validation_fraction: 0.1
  validate_every: 200
  seed: 0
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 3.0 }
