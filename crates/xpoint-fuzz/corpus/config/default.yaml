# The default classical pipeline, written out: RIFT2 keypoints and descriptors, mutual nearest
# neighbours, MAGSAC++. `xpoint register` without --config runs the same (a test checks that
# this file resolves to the embedded default); component settings default in their own types.
infer:
  detector: { type: rift2 }
  matcher: { type: mnn }
  rejector: { type: magsac }
