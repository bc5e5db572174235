# RIFT2 on a two-level scale pyramid: the image, then a copy shrunk to 0.84 by pixel area; both
# levels' keypoints are mapped back to full resolution and matched together, so that a pair
# whose scales differ can match across levels. Otherwise the default pipeline (MNN, MAGSAC++).
# The best of the scale sets measured in docs/classical.md, and not the default: it ties the
# default on RoadScene and its TNO gain comes from the doubled keypoint budget.
infer:
  detector: { type: pyramid, detector: { type: rift2 }, scales: [1.0, 0.84] }
  matcher: { type: mnn }
  rejector: { type: magsac }
