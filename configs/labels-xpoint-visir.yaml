# Self-training labels: the shipped learned model (configs/xpoint-visir.yaml) as the base
# detector of multispectral homographic adaptation. Its probability maps are aggregated as
# soft maps (`soft_maps: true`, not thresholded per view) and accepted by the proposed
# windowing. Run with:
#   xpoint label --config configs/labels-xpoint-visir.yaml --data DIR --out labels.jsonl
labels:
  detector:
    type: learned
    model:
      encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
      heads:
        interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
        descriptor: { type: dense, dim: 256 }
    weights: ../weights/xpoint-visir.safetensors
  acceptance: { type: proposed_window }
  num_homographies: 10
  soft_maps: true
