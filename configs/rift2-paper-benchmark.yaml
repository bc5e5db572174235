# The RIFT2 row as the reference benchmark runs it: mutual NN, MAGSAC with a 2 px threshold.
infer:
  detector: { type: rift2, python_compat: true }
  matcher: { type: mnn, metric: l2 }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
