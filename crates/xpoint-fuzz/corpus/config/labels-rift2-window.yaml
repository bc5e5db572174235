# Pseudo labels from RIFT2 under multispectral homographic adaptation, accepted by `window`
# (the shipped export settings of the reference: 10 views, erosion 3, min_count 5, NMS 8,
# threshold 0.015). Run with: xpoint label --config THIS --data DIR --out labels.jsonl
labels:
  detector: { type: rift2, python_compat: true }
  acceptance: { type: window }
  num_homographies: 10
