# Ablation row RIFT2 (spec §8): no labels and no training; the reference benchmark's classical
# baseline (Python-port RIFT2 keypoints and descriptors, mutual nearest neighbours, MAGSAC 2 px).
# Run all rows with: xpoint ablate configs/ablation --data DIR --out RUNS --preset small|paper
infer:
  detector: { type: rift2, python_compat: true }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
# Measured as the reference benchmark measures (spec §7.5; docs/evaluation.md).
eval: { protocol: reference }
