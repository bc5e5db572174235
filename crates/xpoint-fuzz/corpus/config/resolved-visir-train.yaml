labels:
  detector:
    type: rift2
    nscale: 4
    norient: 6
    npt: 1000
    min_wavelength: 3.0
    mult: 1.6
    sigma_onf: 0.75
    g: 3.0
    k: 1.0
    patch_size: 96
    grid: 6
    nbin: 6
    orientation: true
    ori_peak_ratio: 0.8
    fast_threshold: 1
    python_compat: true
    subpixel: false
    spread_cells: null
  acceptance:
    type: proposed_window
    window_size: 5
  num_homographies: 10
  homographies:
    perspective: true
    scaling: true
    rotation: true
    translation: true
    n_scales: 10
    n_angles: 25
    scaling_amplitude: 0.2
    perspective_amplitude_x: 0.2
    perspective_amplitude_y: 0.2
    patch_ratio: 0.85
    max_angle: 1.57
    allow_artifacts: true
    translation_overflow: 0.1
    corner_homography: null
  seed: 0
  erosion_radius: 3
  mask_border: true
  min_count: 5
  detection_threshold: 0.015
  nms_size: 8
  top_k: 0
  reference_compat: true
  soft_maps: true
model:
  encoder:
    type: cnn
    channels:
    - 1
    - 32
    - 64
    - 96
    - 128
    reflection_pad: true
    batch_norm: true
    bn_first: false
    weights: null
  heads:
    interest_point:
      type: cell65
      hidden: 256
      reflection_pad: true
      batch_norm: true
      bn_first: false
      final_batch_norm: true
      dustbin_weight: 0.025
      assignment: soft
      weights: null
    descriptor:
      type: dense
      dim: 256
      hidden: 256
      reflection_pad: true
      batch_norm: true
      bn_first: false
      final_batch_norm: true
      lambda_d: 250.0
      positive_margin: 1.0
      negative_margin: 0.2
      threshold: 4.0
      use_mask: true
      weights: null
  hom_head_grad_to_encoder: false
train:
  epochs: 3000
  steps: 2400
  batch_size: 8
  accumulate: 1
  lr: 0.001
  weight_decay: 0.0
  decoupled_weight_decay: false
  lr_schedule:
    type: cosine
    min_lr: 0.00001
  warmup_steps: 50
  crop:
  - 128
  - 128
  random_pairs: false
  homographic: true
  homographies:
    perspective: true
    scaling: true
    rotation: true
    translation: true
    n_scales: 10
    n_angles: 25
    scaling_amplitude: 0.2
    perspective_amplitude_x: 0.2
    perspective_amplitude_y: 0.2
    patch_ratio: 0.85
    max_angle: 1.57
    allow_artifacts: true
    translation_overflow: 0.05
    corner_homography: null
  border_reflect: true
  valid_border_margin: 0
  lambda: 1.0
  gamma: 1.0
  unwarped_labels: false
  labels_stay_in_slot: false
  raw_homography_target: false
  validation_fraction: 0.1
  validate_every: 200
  checkpoint_every: 100
  keep_checkpoints: 3
  freeze_encoder_steps: 0
  seed: 0
infer:
  detector:
    type: learned
    detection_threshold: 0.015
    nms_size: 8
    top_k: 0
  min_inliers: 8
  max_pixels: 4000000
  downscale: true
  matcher:
    type: mnn
    metric: l2
    cross_check: true
    max_distance: null
    ratio: null
  rejector:
    type: magsac
    threshold: 3.0
    confidence: 0.9999
    max_iterations: 10000
    seed: 0
    irls_iterations: 10
    sigma_max: null
    plausible:
      max_area_change: 16.0
      allow_mirror: false
    refine: false
