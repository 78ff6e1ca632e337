"""``lbds bench``: every deblurring method × detector × split, as cached Dask work units.

The benchmark of the thesis's chapter 5 on the splits (``lbds.dataset.split``)::

    from lbds.tools.benchmark import run_bench

    run = run_bench(["splits/Sp02.h5", "splits/Sp05.h5"], methods=["none", "wiener", "mid"],
                    detectors=["harris", "fast"], out=Path("report"))
    run.results["splits"]["Sp02"]["harris"]["wiener"]["fd_aroc"]

Modules, one job each: :mod:`~lbds.tools.benchmark.registry` (the method protocol, the tracks,
entry points and ``--method`` specs), :mod:`~lbds.tools.benchmark.builtin` (the built-in methods
and the gyro-aided and blind baselines), :mod:`~lbds.tools.benchmark.methods` (their parameters
and the option checks), :mod:`~lbds.tools.benchmark.plan` (splits, partners and frames cut into
work units), :mod:`~lbds.tools.benchmark.units` (one unit: deblur, FD-AROC, quality),
:mod:`~lbds.tools.benchmark.cache` (cache keys and entries), :mod:`~lbds.tools.benchmark.execute`
(Dask or synchronous execution, :func:`run_bench`), :mod:`~lbds.tools.benchmark.isolation`
(methods of yours in their own processes, time limits, their output checked). The algorithms
live elsewhere: deblurring and registration in :mod:`lbds.tools.restoration`, the metrics in
:mod:`lbds.tools.metrics`; the split files are read only through :mod:`lbds.dataset.split`.

Conventions (the README's "lbds bench" section repeats them for users):

* **Work unit.** One split × sequence × method × batch of frames (``batch`` frames, default 4).
  A unit reads its frames from the split file itself (workers must see the same file system),
  deblurs them, and evaluates every detector on the deblurred frame inside the unit, so only
  numbers (and one small thumbnail per split and method) travel back.
* **Methods.** Plugins in three tracks (:mod:`~lbds.tools.benchmark.registry`: non-blind,
  gyro-aided, blind). Built in: ``none`` (the blurred frame, "No-DB"), ``wiener``, ``rl``
  (Richardson–Lucy), ``krishnan`` (Krishnan–Fergus), ``mid`` (the thesis's multi-image
  deblurring, two frames), non-blind with the split's PSFs: a 1×1 PSF grid runs the plain
  method, a larger grid its tiled spatially varying version (:mod:`lbds.tools.restoration`);
  ``gyro-rl`` (gyro-aided) and ``blind-rl`` (blind) (:mod:`~lbds.tools.benchmark.builtin`).
  Parameters: each method's defaults, overridden per method by ``params``; the run's
  ``method_info`` records every method's name, version, track, origin and parameters.
* **Isolation.** A method of yours (``--method``, an entry point) runs in a process of its own
  with a copy of each frame and a time limit per frame (``method_timeout_s``, default 600 s);
  a built-in gets copies of its arrays. An exception, ``sys.exit`` or a dead process is one
  line naming the method, the frame and the ``file:line`` of the raise; a returned frame must
  have the frame's shape, real float values, all finite, on the scale ``[0, 1]`` (its median
  within 0.25 of it) (:mod:`~lbds.tools.benchmark.isolation`).
* **Multi-image.** ``mid`` defaults to multi-frame Richardson–Lucy (``mode="rl"``, 30
  iterations, :func:`lbds.tools.restoration.multi_image`): the thesis's two frames, R-L's
  positivity as the regulariser. ``mode="select"`` is the thesis's own per-frequency selection
  (eqs. 2.15–2.18) and ``mode="regularised"`` the multi-frame Wiener filter, both with ``nsr``
  (``--param mid.mode=select``). On the rail splits both linear variants beat Wiener but not
  R-L (their ringing at the pair's shared zeros costs corners); see docs/reproduction.md.
* **Multi-image partner.** Rail frames (``trigger_index >= 0``): the frame with the same trigger
  index in the same scene of the next speed's split (:data:`RAIL_SPLITS`: Sp02 with Sp03, Sp03
  with Sp05, …, Sp11 with Sp13; the last, Sp13, with Sp11), found beside the split by file name
  (``Sp03.h5`` next to ``Sp02.h5``). The frames show the same view; a residual translation is
  taken from their ground-truth corners when that is unambiguous. Free-running frames: the next
  frame of the sequence (the last frame: the previous one), registered by the rotation the
  synchronised gyro gives between the two mid-exposure instants, as the homography
  ``K Rᵀ K⁻¹``, then refined by the images themselves (ECC, for what the camera's translation
  moved; :func:`lbds.tools.restoration.registration.refine_by_image`). The partner's PSF grid is
  used as it is: the motion between consecutive frames moves a kernel by a fraction of a cell.
  The registration itself is :mod:`lbds.tools.restoration.registration`.
* **Restored frame.** Clipped to ``[0, 1]`` (what a saved 8-bit frame would keep) before the
  detectors and the quality metrics see it.
* **Thresholds** (``thresholds="fixed"``, the default): every method, frame and split of a
  detector is scored at the same thresholds, :func:`lbds.tools.metrics.detector_thresholds`;
  ``"sweep"`` gives each restored frame its own (:func:`lbds.tools.metrics.sweep_thresholds`).
  Both are defined, with their trade-offs, in :mod:`lbds.tools.metrics.fdaroc` ("Thresholds").
  FD-AROC and MinDist are computed per frame (points sorted by FPR, closed by ``(0, 0)`` and
  ``(1, TPR_max)``) and averaged over the frames; the ROC plotted is the mean (FPR, TPR) over
  the frames at each threshold.
* **Matching radius.** The circle's diameter is the frame's blur extent (§3.4.1); its radius
  at least the detector's localisation floor (:data:`lbds.tools.metrics.LOCALISATION_FLOOR_PX`:
  Harris 2, FAST 3.5 px) and (``cap_radius=True``, the default) at most half the median spacing
  of the frame's ground-truth corners (:func:`lbds.tools.metrics.corner_spacing`): ``radius =
  max(floor, min(blur_px / 2, spacing / 2))`` (:mod:`lbds.tools.metrics.fdaroc`, "Matching",
  says why). ``protocol="thesis"`` counts as §3.4.1 (every detection in the full, uncapped
  circle is a true positive; same module).
* **Sharp row.** The built-in ``sharp`` (track ``reference``) scores each frame's sharp
  reference as a frame without blur (radius = the floor), where the split has one: what the
  metric gives a frame with no motion, which every blurred frame should score below.
* **Quality.** PSNR, SSIM and NCC (:mod:`lbds.tools.metrics.quality`) against the sharp
  reference where the split has one, else absent; ``seconds_per_frame`` is the deblurring time
  alone (partner registration included, reading and detectors excluded).
* **Cache.** Each unit's result is stored as ``<out>/.cache/<key>.json``; the key hashes the
  split file's path, size and modification time (and the partner split's), the sequence, the
  frame indices, the method and its parameters, the detectors, the thresholds and the lbds
  version, so a rerun computes only the units whose inputs changed. Each entry carries the
  SHA-256 of its content and is checked on reading: one that does not parse into the unit's
  record, or whose content changed, is computed again, counted (``units_cache_rejected``) and
  named in one warning.
* **Scheduler.** ``None``: a ``dask.distributed.LocalCluster`` of processes with one thread each
  (``workers`` of them, default the number of cores); ``"tcp://host:port"``: an existing Dask
  scheduler; ``"synchronous"``: every unit in this process, one after the other (debugging).
"""

from lbds.tools.benchmark.cache import CACHE_FORMAT
from lbds.tools.benchmark.execute import BenchRun, run_bench
from lbds.tools.benchmark.methods import (
    DEFAULT_PARAMS,
    METHOD_LABELS,
    METHODS,
    PARAM_RANGES,
    check_detectors,
    check_param,
    method_params,
    parse_param,
    resolve_methods,
)
from lbds.tools.benchmark.plan import (
    RAIL_SPLITS,
    Unit,
    checked_split,
    partner_split_name,
    plan_units,
)
from lbds.tools.benchmark.registry import (
    TRACKS,
    Method,
    MethodInput,
    available_methods,
    load_method,
    method,
)
from lbds.tools.benchmark.units import group_units, run_unit, run_units
from lbds.tools.metrics.fdaroc import THRESHOLD_RANGES, detector_thresholds

__all__ = [
    "CACHE_FORMAT",
    "DEFAULT_PARAMS",
    "METHODS",
    "METHOD_LABELS",
    "PARAM_RANGES",
    "RAIL_SPLITS",
    "THRESHOLD_RANGES",
    "TRACKS",
    "BenchRun",
    "Method",
    "MethodInput",
    "Unit",
    "available_methods",
    "check_detectors",
    "check_param",
    "checked_split",
    "detector_thresholds",
    "group_units",
    "load_method",
    "method",
    "method_params",
    "parse_param",
    "partner_split_name",
    "plan_units",
    "resolve_methods",
    "run_bench",
    "run_unit",
    "run_units",
]
