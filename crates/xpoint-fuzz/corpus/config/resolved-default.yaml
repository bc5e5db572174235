infer:
  detector:
    type: rift2
    nscale: 4
    norient: 6
    npt: 1000
    min_wavelength: 3.0
    mult: 1.6
    sigma_onf: 0.75
    g: 3.0
    k: 1.0
    patch_size: 96
    grid: 6
    nbin: 6
    orientation: true
    ori_peak_ratio: 0.8
    fast_threshold: 1
    python_compat: false
    subpixel: false
    spread_cells: null
  min_inliers: 8
  max_pixels: 4000000
  downscale: true
  matcher:
    type: mnn
    metric: l2
    cross_check: true
    max_distance: null
    ratio: null
  rejector:
    type: magsac
    threshold: 3.0
    confidence: 0.9999
    max_iterations: 10000
    seed: 0
    irls_iterations: 10
    sigma_max: null
    plausible:
      max_area_change: 16.0
      allow_mirror: false
    refine: false
