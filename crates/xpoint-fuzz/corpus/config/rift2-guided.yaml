# The classical default with guided matching: after the first MAGSAC++ estimate, match again
# among keypoints the estimate brings within 8 px of each other, and estimate again (three rounds).
# Measured against the default in docs/training.md; run with:
#   xpoint register A B --out DIR --config configs/rift2-guided.yaml
infer:
  detector: { type: rift2 }
  matcher: { type: mnn }
  rejector: { type: magsac }
  guided: { radius_px: 8, rounds: 3 }
