"""``lbds export``: recordings → one benchmark split (HDF5, ``schemas/split_layout.json``).

Per recording, one sequence:

1. The sync result (``RUN.sync.json`` beside the recording, or :func:`synchronise` when there is
   none) places every stream and each frame's exposure on the rig timeline
   (:mod:`lbds.dataset.timeline`).
2. Each frame's motion during its exposure (:mod:`lbds.dataset.exposure_motion`) gives its pixel
   trajectories on a grid of tiles and so its PSF grid (:mod:`lbds.dataset.psf`, §2.3.1, §2.4)
   and ``blur_px``, the largest trajectory diameter.
3. Ground-truth corners (:mod:`lbds.dataset.corners`) and the §3.3 blur estimate
   (:mod:`lbds.dataset.blur_measure`).
4. :class:`lbds.dataset.split_writer.SplitWriter` streams frames and kernels into the file.

The two rigs differ (the module docstring of :mod:`lbds.dataset.exposure_motion`):

* **Robot** (FOG + mocap, a free-running camera): every frame is a benchmark frame; kernels are
  referenced to mid-exposure; corners are the wall pattern's (calibration ``target``) projected
  with the mid-exposure pose; the §3.3 estimate runs over blocks of 10 frames as in the thesis.
  A frame whose exposure is not covered by the FOG is left out (counted, logged).
* **Rail** (encoder, a triggered camera): the frames taken with the cart at rest are the sharp
  references; each blurred frame is paired with the reference of its trigger position
  (``frames/trigger_index``); kernels are referenced to the reference frame's view, so
  ``blurred = kernel ∗ sharp`` and the corners found on the reference are the blurred frame's
  truth; the §3.3 estimate uses the frame's own reference.
* Either rig: a frame without its image or its frame info (the end of a recovered recording) is
  left out and counted (``ExportSummary.skipped``, the sequence's ``sync`` notes); images and
  frame info are paired by frame id (:mod:`lbds.dataset.frame_match`).

The frames are encoded in batches on a pool of processes (:mod:`.batches`; ``workers``): each
batch reads its images once, rasterises their kernels, measures the robot's §3.3 estimate and
deflates every chunk; the writer stores them in order, so the file is the same byte for byte
whatever the number of workers. A rail set reads its images once more while planning (the
references' corners and the §3.3 estimates against them).

The package, by stage: :mod:`.plans` (the sequence plan and what both rigs share),
:mod:`.robot` and :mod:`.rail` (each rig's plan), :mod:`.batches` (the frames encoded),
:mod:`.run` (sync results, planning each recording, writing the split).
"""

from lbds.dataset.export.plans import (
    BLUR_WINDOW,
    DEFAULT_GRID,
    MAX_KERNEL_SIZE,
    MOTION_MARGIN_S,
    REST_TRAVEL_M,
    SPLIT_NAMES,
    SequencePlan,
    sequence_name,
    sha256_of,
)
from lbds.dataset.export.run import (
    ExportSummary,
    default_sync_path,
    export_split,
    load_sync,
    plan_sequence,
    write_sequence,
)

__all__ = [
    "BLUR_WINDOW",
    "DEFAULT_GRID",
    "MAX_KERNEL_SIZE",
    "MOTION_MARGIN_S",
    "REST_TRAVEL_M",
    "SPLIT_NAMES",
    "ExportSummary",
    "SequencePlan",
    "default_sync_path",
    "export_split",
    "load_sync",
    "plan_sequence",
    "sequence_name",
    "sha256_of",
    "write_sequence",
]
