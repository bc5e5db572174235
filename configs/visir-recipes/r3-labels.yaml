# Labels of recipe r3 (docs/training.md): the shipped model as the base detector, its soft
# probability maps aggregated over 5 views (half the export default, since a network pass per
# view and image makes model labels about ten times slower than RIFT2's), accepted by the
# proposed windowing. Run with:
#   xpoint label --config configs/visir-recipes/r3-labels.yaml --data DATA --exclude BENCH --out runs/r3/labels.jsonl
labels:
  detector: { type: learned, weights: ../../weights/xpoint-visir.safetensors }
  acceptance: { type: proposed_window }
  num_homographies: 5
  min_count: 3
  soft_maps: true
model:
  encoder: { type: cnn, channels: [1, 32, 64, 96, 128], reflection_pad: true }
  heads:
    interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
    descriptor: { type: dense, dim: 256 }
