# RIFT2 with plain RANSAC instead of MAGSAC++ (a baseline for the rejector).
infer:
  detector: { type: rift2 }
  matcher: { type: mnn }
  rejector: { type: ransac, threshold: 3.0 }
