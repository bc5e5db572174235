model:
  encoder:
    type: cnn
    channels:
    - 1
    - 64
    - 64
    - 128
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
