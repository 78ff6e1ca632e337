"""Recordings → one split: the sync result of each recording, its plan, and the writing."""

# K, R are matrices, as in the thesis.

import dataclasses
import json
import logging
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export.batches import encoded_frames
from lbds.dataset.export.plans import (
    ROBOT_SPLITS,
    SPLIT_NAME_PATTERN,
    SPLIT_NAMES,
    SequencePlan,
    sequence_name,
    sha256_of,
)
from lbds.dataset.export.pool import BatchPool
from lbds.dataset.export.rail import plan_rail
from lbds.dataset.export.robot import plan_robot
from lbds.dataset.split_writer import SplitWriter
from lbds.dataset.sync_result import SyncResult
from lbds.dataset.timeline import read_timeline
from lbds.schemas.arrays import FloatArray
from lbds.schemas.calibration import Calibration, resolve_calibration
from lbds.schemas.camera import Camera
from lbds.schemas.errors import (
    ConfigError,
    InputError,
    RecordingError,
    SplitError,
    SyncResultError,
)
from lbds.schemas.outputs import refuse_inputs
from lbds.schemas.recording.parts import recording_stem
from lbds.schemas.recording.reader import Recording, recording_identity
from lbds.schemas.recording.streams import IMU_MESSAGE_TYPE
from lbds.schemas.topics import META_CALIBRATION, RAIL

log = logging.getLogger(__name__)

#: ``progress(what, done, total)``
Progress = Callable[[str, int, int], None]

#: Workers by default, at most: beyond them the main process (the timeline, the writes) is the
#: bottleneck, and each worker holds its own copy of the libraries.
DEFAULT_WORKERS = 4


@dataclass(frozen=True)
class ExportSummary:
    """What one export wrote."""

    path: Path
    split: str
    sequences: dict[str, int]  # name → frames
    skipped: dict[str, int]  # name → frames left out
    seconds: float
    notes: dict[str, list[str]] = field(default_factory=dict)  # name → what to know about it


def default_sync_path(recording: Path) -> Path:
    """``RUN.sync.json`` beside ``RUN.mcap`` or ``RUN.parts.json`` (where ``lbds sync`` is told
    to write it)."""
    return recording.with_name(recording_stem(recording) + ".sync.json")


def load_sync(
    recording: Path,
    sync_path: Path | None = None,
    *,
    calibration_files: Sequence[Path] = (),
    calibration: Calibration | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """The recording's sync result: ``sync_path``, else ``RUN.sync.json`` beside it, else computed.

    A sync file is read and validated (:meth:`~lbds.dataset.sync_result.SyncResult.from_json`)
    and refused when it was made of another recording or with another calibration than the
    export's (:meth:`~lbds.dataset.sync_result.SyncResult.check_made_of`; a file written
    before sync results recorded them is used with a note). A sync computed here is a visible
    stage of the export: a progress step (``synchronising RUN.mcap``), a log line, a note, and
    ``computed_during_export`` in its result. It is not kept; a later export computes it again,
    so run ``lbds sync`` first to keep one.

    Args:
        recording: the recording.
        sync_path: its sync file; None: ``RUN.sync.json`` beside it, else computed.
        calibration_files: laid over the recording's calibration (used when ``calibration`` is
            None).
        calibration: the export's resolved calibration
            (:func:`lbds.schemas.calibration.resolve_calibration`).
        progress: ``progress(what, done, total)``.

    Returns:
        The result's JSON form (:meth:`~lbds.dataset.sync_result.SyncResult.to_json`).

    Raises:
        SyncResultError: the sync file cannot be read or is not a sync result.
        SyncMismatch: it was made of another recording or with another calibration.
        RecordingError: the computed sync refuses (:func:`~lbds.dataset.camera_sync.synchronise`).
    """
    with Recording(recording) as rec:
        identity = recording_identity(rec)
        if calibration is None:
            calibration = resolve_calibration(
                rec.metadata().get(META_CALIBRATION), list(calibration_files), source=str(recording)
            )
    candidate = sync_path or default_sync_path(recording)
    if candidate.exists():
        try:
            document = json.loads(candidate.read_text())
        except (OSError, ValueError) as err:
            raise SyncResultError(
                f"{candidate}: not a sync result ({err}); synchronise {recording} again"
            ) from err
        result = SyncResult.from_json(document, source=str(candidate))
        notes = result.check_made_of(
            recording_id=identity,
            calibration_hash=calibration.content_hash,
            source=str(candidate),
            recording=str(recording),
        )
        for note in notes:
            log.warning("%s", note)
        log.info("%s: using the sync result %s", recording, candidate)
        return dataclasses.replace(result, notes=[*result.notes, *notes]).to_json()
    if sync_path is not None:
        raise SyncResultError(f"{sync_path}: no such sync file; synchronise {recording} first")
    log.info(
        "%s: no sync result %s beside it; synchronising it now (`lbds sync %s` into %s "
        "keeps one)", recording, candidate.name, recording, candidate,
    )  # fmt: skip
    step = f"synchronising {recording.name} (no {candidate.name})"
    if progress is not None:
        progress(step, 0, 1)
    computed = synchronise(recording, calibration=calibration)
    if progress is not None:
        progress(step, 1, 1)
    note = f"sync computed during export: no {candidate.name} beside the recording"
    return dataclasses.replace(
        computed, notes=[*computed.notes, note], computed_during_export=True
    ).to_json()


def plan_sequence(
    recording: Path,
    sync: dict[str, Any],
    *,
    name: str | None = None,
    grid: tuple[int, int] | None = None,
    calibration_files: Sequence[Path] = (),
    calibration: Calibration | None = None,
    progress: Progress | None = None,
    blur_estimates: bool = True,
    pool: BatchPool | None = None,
) -> SequencePlan:
    """Read a recording and compute everything of its sequence but the kernels' rasters.

    Args:
        recording: the ``.mcap``.
        sync: its sync result.
        name: the sequence name; default from the file name.
        grid: PSF grid (Gy, Gx), or None for the rig's default.
        calibration_files: calibration files laid over the recording's calibration record
            in order (:func:`lbds.schemas.calibration.with_overrides`) before anything is
            computed: a ``camera.yaml`` replaces the camera (lens, shutter), a rig calibration
            the ``R_camera_*`` rotations. Used when ``calibration`` is None.
        calibration: the resolved calibration (:func:`lbds.schemas.calibration.
            resolve_calibration`), as the export resolved it once.
        progress: ``progress(what, done, total)``.
        blur_estimates: measure the robot's §3.3 estimates here; False leaves them to the
            writing (:func:`write_sequence`, which reads the images then).
        pool: where the robot's per-frame trajectories and corners are computed (None: here).

    Raises:
        RecordingError: the recording lacks what its rig needs (a gyro for the robot, the
            encoder and references for the rail, the calibration), or a calibration file is
            unsound.
        InputError: a calibration file cannot be read.
    """
    pool = pool or BatchPool(1)
    checksum = pool.submit(sha256_of, recording)  # while the timeline is read
    timeline = read_timeline(recording, sync)
    if calibration is None:
        calibration = resolve_calibration(
            timeline.calibration, list(calibration_files), source=str(recording)
        )
    files = calibration.files
    if files:
        metadata = {**timeline.metadata, META_CALIBRATION: calibration.as_dict()}
        timeline = dataclasses.replace(timeline, metadata=metadata)
        log.info(
            "%s: calibration from %s over the recording's",
            recording, ", ".join(str(f) for f in files),
        )  # fmt: skip
    record = timeline.calibration
    for key in ("camera_matrix", "image_size"):
        if key not in record:
            raise RecordingError(f"{recording}: the calibration record has no {key}")
    if "rail" in timeline.motion:
        plan = plan_rail(recording, timeline, name, grid, progress)
    elif timeline.rotation is not None:
        plan = plan_robot(
            recording, timeline, name, grid, progress, blur_estimates=blur_estimates, pool=pool
        )
    else:
        raise RecordingError(
            f"{recording}: neither rail encoder samples nor a FOG, 3DM-GX1 or "
            f"{IMU_MESSAGE_TYPE} topic; nothing gives the camera's motion"
        )
    plan.attrs["source_checksum"] = checksum.result()
    if files:
        plan.notes.append("calibration overridden by " + ", ".join(Path(f).name for f in files))
    return plan


def _corner_arrays(corners: list[FloatArray]) -> tuple[FloatArray, NDArray[np.int64]]:
    counts = [len(c) for c in corners]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    points = np.concatenate(corners) if corners else np.zeros((0, 2))
    return points.reshape(-1, 2), offsets


def write_sequence(
    writer: SplitWriter,
    plan: SequencePlan,
    progress: Progress | None,
    *,
    pool: BatchPool | None = None,
) -> None:
    """Write one planned sequence, its frames encoded in batches on ``pool`` (None: here)."""
    points, offsets = _corner_arrays(plan.corners)
    sync_attrs = {key: value for key, value in plan.sync.items() if key != "notes"}
    sync_attrs["notes"] = list(plan.sync.get("notes", [])) + plan.notes
    writer.add_sequence(
        plan.name,
        attrs=plan.attrs,
        blurred=encoded_frames(plan, pool or BatchPool(1)),
        t_exposure=plan.t_exposure,
        blur_px=plan.blur_px,
        centers=plan.centers,
        corners_points=points,
        corners_offsets=offsets,
        motion=plan.motion,
        trigger_index=plan.trigger_index,
        sync_attrs=sync_attrs,
        progress=None if progress is None else lambda d, n: progress(f"{plan.name} frames", d, n),
    )


def export_split(
    recordings: Sequence[str | os.PathLike[str]],
    *,
    split: str,
    out: str | os.PathLike[str],
    grid: tuple[int, int] | None = None,
    sync_paths: Sequence[str | os.PathLike[str] | None] | None = None,
    names: Sequence[str] | None = None,
    description: str = "",
    calibration_files: Sequence[str | os.PathLike[str]] = (),
    progress: Progress | None = None,
    workers: int | None = None,
) -> ExportSummary:
    """Export recordings as the sequences of one split file.

    Args:
        recordings: the ``.mcap`` files, one sequence each.
        split: the split's name: one of the thesis's (:data:`SPLIT_NAMES`: its rail sets take
            rail recordings, ``SensoRHex`` robot ones) or a user's own (letters, digits and
            ``_ . + -``), whose sequences take the layout their recordings imply.
        out: the ``.h5`` to write (replaced; written to a hidden temporary file beside it and
            renamed at the end); never one of the recordings or sync files (by file identity).
        grid: PSF grid (Gy, Gx); None: :data:`DEFAULT_GRID`, 1 × 1 for a sideways rail set.
        sync_paths: per recording its sync result, or None for ``RUN.sync.json`` / computed
            (:func:`load_sync`).
        names: sequence names; default from the file names.
        description: stored in the file's root attributes.
        calibration_files: calibration files laid over every recording's calibration
            record, in order (:func:`plan_sequence`); the split stores the result.
        progress: ``progress(what, done, total)``.
        workers: processes that encode the frames (read, rasterise, measure, deflate; the
            file is the same byte for byte whatever their number); None: one per CPU, at
            most :data:`DEFAULT_WORKERS`; 1: in this process.

    Raises:
        ConfigError: a split name with other characters, or a thesis split of the other rig
            (a robot recording in a rail set, a rail one in ``SensoRHex``); workers < 1.
        InputError: a calibration file that is not there (``parameter`` calibration_files).
        OutputError: ``out`` is an input, or cannot be written (disk full: "no space left on");
            nothing is left behind and an existing ``out`` is untouched.
        LbdsError: a recording cannot be exported.
    """
    began = time.perf_counter()
    if not re.match(SPLIT_NAME_PATTERN, split):
        raise ConfigError(
            f"split={split!r} is not a split name: letters, digits and _ . + - only, starting "
            "with a letter or digit",
            parameter="split",
        )
    paths = [Path(r) for r in recordings]
    if not paths:
        raise SplitError("give at least one recording to export")
    syncs = list(sync_paths) if sync_paths is not None else [None] * len(paths)
    labels = list(names) if names is not None else [sequence_name(p) for p in paths]
    if len(syncs) != len(paths) or len(labels) != len(paths):
        raise SplitError("give one sync file and one name per recording (or none)")
    if len(set(labels)) != len(labels):
        raise SplitError(f"two recordings give the same sequence name: {labels}; rename one")
    for path in paths:
        if not path.exists():
            raise RecordingError(f"{path}: no such recording")
    overrides = [Path(f) for f in calibration_files]
    for file in overrides:
        if not file.is_file():
            raise InputError(f"{file}: no such file", parameter="calibration_files")
    beside = [default_sync_path(p) for p in paths]
    refuse_inputs(out, [*paths, *syncs, *beside, *overrides])
    if workers is not None and workers < 1:
        raise ConfigError(f"workers={workers}: give 1 or more", parameter="workers")
    count = min(os.cpu_count() or 1, DEFAULT_WORKERS) if workers is None else workers
    calibrations = [_opened(path, split, overrides) for path in paths]  # before any worker starts
    with BatchPool(count) as pool:
        plans = _plans(paths, syncs, labels, calibrations, grid, progress, pool)
        _write_split(plans, out, split, description, progress, pool)
    for plan in plans:
        for note in plan.notes:
            log.info("%s: %s", plan.name, note)
    return ExportSummary(
        path=Path(out),
        split=split,
        sequences={plan.name: len(plan.frame_ids) for plan in plans},
        skipped={plan.name: plan.skipped for plan in plans},
        seconds=time.perf_counter() - began,
        notes={plan.name: _export_notes(plan) for plan in plans},
    )


def _plans(
    paths: list[Path],
    syncs: Sequence[str | os.PathLike[str] | None],
    labels: list[str],
    calibrations: list[Calibration],
    grid: tuple[int, int] | None,
    progress: Progress | None,
    pool: BatchPool,
) -> list[SequencePlan]:
    """Each recording's sync result and plan (the robot's §3.3 estimates left to the writing)."""
    plans: list[SequencePlan] = []
    for path, sync_path, label, calibration in zip(paths, syncs, labels, calibrations, strict=True):
        sync = load_sync(
            path,
            None if sync_path is None else Path(sync_path),
            calibration=calibration,
            progress=progress,
        )
        plan = plan_sequence(
            path, sync, name=label, grid=grid, calibration=calibration, progress=progress,
            blur_estimates=False, pool=pool,
        )  # fmt: skip
        plans.append(plan)
    return plans


def _write_split(
    plans: list[SequencePlan],
    out: str | os.PathLike[str],
    split: str,
    description: str,
    progress: Progress | None,
    pool: BatchPool,
) -> None:
    """The split file: the calibration of the first plan, then every sequence."""
    sources = {plan.attrs["recording_source"] for plan in plans}
    source = (
        "imported" if "imported" in sources
        else "simulated" if sources == {"simulated"}
        else "recorded"
    )  # fmt: skip
    first = plans[0].calibration
    _check_same_camera(plans)
    with SplitWriter(out, split=split, source=source, description=description) as writer:
        eye = np.eye(3).tolist()
        camera = Camera.from_calibration(first, source=str(plans[0].recording))
        writer.write_calibration(
            camera_matrix=camera.camera_matrix,
            distortion=camera.distortion,
            lens_model=camera.lens_model,
            line_delay_s=camera.line_delay_s,
            image_size=first["image_size"],
            R_camera_fog=first.get("R_camera_fog", eye),
            R_camera_imu=first.get("R_camera_imu", eye),
            R_camera_body=first.get("R_camera_body", eye),
        )
        for plan in plans:
            write_sequence(writer, plan, progress, pool=pool)


def _opened(path: Path, split: str, overrides: list[Path]) -> Calibration:
    """A recording opened (complete, of the split's rig) and its calibration resolved."""
    with Recording(path) as rec:
        recorded = rec.metadata().get(META_CALIBRATION)
        _check_thesis_layout(split, path, is_rail=RAIL.name in rec.topics)
    return resolve_calibration(recorded, overrides, source=str(path))


def _check_thesis_layout(split: str, path: Path, *, is_rail: bool) -> None:
    """Refuse a recording of the other rig in one of the thesis's splits (a user's split name
    takes either)."""
    if split not in SPLIT_NAMES:
        return
    robot = split in ROBOT_SPLITS
    if robot == is_rail:
        wants = "the robot's recordings" if robot else "rail recordings (with rail encoder)"
        has = "a rail recording" if is_rail else "a robot recording (no rail encoder)"
        raise ConfigError(
            f"split={split!r} is the thesis's split of {wants}; {path} is {has}: give the split "
            "a name of your own",
            parameter="split",
        )


def _export_notes(plan: SequencePlan) -> list[str]:
    """What a user should read about one sequence: frames left out, a sync computed here (its
    last note says so)."""
    notes = list(plan.sync.get("notes", []))
    computed = notes[-1:] if plan.sync.get("computed_during_export", False) else []
    return computed + plan.notes


def _check_same_camera(plans: list[SequencePlan]) -> None:
    first = plans[0].calibration
    camera = Camera.from_calibration(first, source=str(plans[0].recording))
    for plan in plans[1:]:
        other = plan.calibration
        theirs = Camera.from_calibration(other, source=str(plan.recording))
        same = (
            np.allclose(theirs.camera_matrix, camera.camera_matrix)
            and list(other["image_size"]) == list(first["image_size"])
            and theirs.lens_model == camera.lens_model
            and theirs.distortion.shape == camera.distortion.shape
            and np.allclose(theirs.distortion, camera.distortion)
            and np.isclose(theirs.line_delay_s, camera.line_delay_s, rtol=1e-9, atol=0.0)
        )
        if not same:
            raise SplitError(
                f"{plan.recording}: another camera calibration than {plans[0].recording}; "
                "export it to its own split"
            )
