# SURF keypoints and descriptors (OpenCV's defaults), mutual nearest neighbours, MAGSAC++.
infer:
  detector: { type: surf, hessian_threshold: 100.0 }
  matcher: { type: mnn }
  rejector: { type: magsac }
