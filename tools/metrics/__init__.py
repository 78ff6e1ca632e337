"""The metrics of the benchmark: FD-AROC over corner detectors, and reference-based quality.

* :mod:`~lbds.tools.metrics.fdaroc` -- the feature-detection ROC (thesis §3.4), its area
  FD-AROC and MinDist, the thresholds (shared or per frame) and the one-to-one matching; every
  convention in its docstring.
* :mod:`~lbds.tools.metrics.detectors` -- the corner detectors (Harris, Shi-Tomasi, FAST, ORB,
  SIFT) as the metric uses them: responses, candidates after non-maximum suppression,
  detections at a threshold.
* :mod:`~lbds.tools.metrics.quality` -- PSNR, SSIM, NCC, … (thesis Table 3.1, Tables 5.3-5.5).

Everything is re-exported here::

    from lbds.tools.metrics import roc_curve

    curve = roc_curve(restored, corners, blur_px=frame.blur_px, detector="harris",
                      thresholds="fixed")  # lbds bench's conventions
    curve.fd_aroc, curve.min_dist
"""

from lbds.tools.metrics import detectors, fdaroc, quality
from lbds.tools.metrics.detectors import (
    DETECTORS,
    Detector,
    candidates,
    detect,
    fast_response,
    harris_response,
    shi_tomasi_response,
)
from lbds.tools.metrics.fdaroc import (
    LOCALISATION_FLOOR_PX,
    PROTOCOLS,
    SPACINGS,
    THRESHOLD_MODES,
    THRESHOLD_RANGES,
    RocCurve,
    corner_spacing,
    detector_thresholds,
    fd_aroc,
    match_one_to_one,
    min_dist,
    roc_curve,
    roc_from_candidates,
    roc_points,
    sweep_thresholds,
)
from lbds.tools.metrics.quality import (
    SsimReference,
    cornerness,
    mae,
    mse,
    ncc,
    nrmse,
    psnr,
    sift_descriptor_distances,
    sift_descriptor_error,
    sift_keypoint_count,
    ssim,
)

__all__ = [
    "DETECTORS",
    "LOCALISATION_FLOOR_PX",
    "PROTOCOLS",
    "SPACINGS",
    "THRESHOLD_MODES",
    "THRESHOLD_RANGES",
    "Detector",
    "RocCurve",
    "SsimReference",
    "candidates",
    "corner_spacing",
    "cornerness",
    "detect",
    "detector_thresholds",
    "detectors",
    "fast_response",
    "fd_aroc",
    "fdaroc",
    "harris_response",
    "mae",
    "match_one_to_one",
    "min_dist",
    "mse",
    "ncc",
    "nrmse",
    "psnr",
    "quality",
    "roc_curve",
    "roc_from_candidates",
    "roc_points",
    "shi_tomasi_response",
    "sift_descriptor_distances",
    "sift_descriptor_error",
    "sift_keypoint_count",
    "ssim",
    "sweep_thresholds",
]
