# The embedded defaults: the classical registration pipeline `xpoint register` runs without
# --config. A user's file is overlaid on this; component settings default in their own structs.
infer:
  detector: { type: rift2 }
  matcher: { type: mnn }
  rejector: { type: magsac }
