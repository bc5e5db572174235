# The classical default pipeline (RIFT2, mutual nearest neighbours, MAGSAC++), the baseline the
# trained VIS/IR model is compared with. Run both rows with:
#   xpoint ablate configs/visir-train --data ../shared/data/roadscene/train --out runs/visir --preset paper
infer:
  detector: { type: rift2 }
  matcher: { type: mnn }
  rejector: { type: magsac }
