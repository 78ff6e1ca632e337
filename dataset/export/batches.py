"""A sequence's frames encoded in batches, on a pool of processes or inline: each batch reads its
images once (by their log times, through the MCAP chunk index), rasterises their PSF grids,
measures the robot's §3.3 estimate over its blocks, and deflates every chunk; the writer stores
the chunks in order (:class:`~lbds.dataset.split_writer.EncodedFrames`).

The batches hold a whole number of the §3.3 estimate's blocks (:data:`BATCH_FRAMES`), so a
frame's estimate is the same whatever the number of workers, and so is every byte written.
"""

import itertools
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lbds.acquire.virtual_rig.sharp_references import SharpReferences
from lbds.dataset import psf
from lbds.dataset.export.plans import BLUR_WINDOW, SequencePlan
from lbds.dataset.export.pool import BatchPool
from lbds.dataset.export.robot import block_estimates
from lbds.dataset.split_writer import EncodedFrame, EncodedFrames, FrameLayout
from lbds.dataset.timeline import iter_images
from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import RecordingError

#: Frames per batch: two blocks of the §3.3 estimate.
BATCH_FRAMES = 2 * BLUR_WINDOW


@dataclass(frozen=True)
class FrameBatch:
    """Consecutive frames of one sequence, all a worker needs to encode them.

    Attributes:
        where: the sequence, for messages.
        first: the batch's first frame's index in the sequence.
        frame_ids: (B,) the frames' ids, in recording order.
        log_time_ns: (B,) their images' log times.
        paths: (B, S, P, 2) the tile centres' trajectories.
        blur_estimate_px: (B,) the §3.3 estimates of the plan, or None: measured here over
            blocks of :data:`BLUR_WINDOW` frames (the robot).
        sharp_ids: (B,) the frame id of each frame's sharp reference in the recording (a rail
            set), with ``sharp_log_time_ns`` (B,) its log time; or None.
        sharp_file: a simulated run's rendered references, or None.
    """

    where: str
    recording: Path
    layout: FrameLayout
    first: int
    frame_ids: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    paths: FloatArray
    blur_estimate_px: FloatArray | None
    sharp_ids: NDArray[np.int64] | None = None
    sharp_log_time_ns: NDArray[np.int64] | None = None
    sharp_file: Path | None = None


def frame_batches(plan: SequencePlan) -> list[FrameBatch]:
    """The plan's frames in batches of :data:`BATCH_FRAMES` (the frames' shape from the first).

    Raises:
        RecordingError: the images are not in frame-id order in the recording.
    """
    _check_image_order(plan)
    gy, gx = plan.centers.shape[:2]
    first_image = _images(plan.recording, plan.frame_ids[:1], plan.image_log_time_ns[:1])[0]
    layout = FrameLayout(
        shape=first_image.shape,
        kernel_shape=(gy, gx, plan.kernel_size, plan.kernel_size),
        sharp=plan.sharp_ids is not None or plan.sharp_file is not None,
    )
    batches = []
    for first in range(0, len(plan.frame_ids), BATCH_FRAMES):
        run = slice(first, first + BATCH_FRAMES)
        batches.append(
            FrameBatch(
                where=f"{plan.recording}: sequence {plan.name}",
                recording=plan.recording,
                layout=layout,
                first=first,
                frame_ids=plan.frame_ids[run],
                log_time_ns=plan.image_log_time_ns[run],
                paths=plan.paths[run],
                blur_estimate_px=None if plan.blur_estimate_px is None
                else plan.blur_estimate_px[run],
                sharp_ids=None if plan.sharp_ids is None else plan.sharp_ids[run],
                sharp_log_time_ns=None if plan.sharp_log_time_ns is None
                else plan.sharp_log_time_ns[run],
                sharp_file=plan.sharp_file,
            )
        )  # fmt: skip
    return batches


def _check_image_order(plan: SequencePlan) -> None:
    """The images come in frame-id order (the batches read them by time)."""
    behind = np.flatnonzero(np.diff(plan.image_log_time_ns) < 0)
    if behind.size:
        raise RecordingError(
            f"{plan.recording}: image {int(plan.frame_ids[behind[0] + 1])} is out of frame-id "
            "order; rewrite the recording with its images in the camera's order"
        )


def encode_batch(batch: FrameBatch) -> list[EncodedFrame]:
    """One batch's frames encoded (the job of a worker)."""
    images = _images(batch.recording, batch.frame_ids, batch.log_time_ns)
    estimates = (
        block_estimates(images) if batch.blur_estimate_px is None else batch.blur_estimate_px
    )
    sharp = _sharp_images(batch)
    size = batch.layout.kernel_shape[2]
    gy, gx = batch.layout.kernel_shape[:2]
    return [
        batch.layout.encode(
            batch.where,
            batch.first + i,
            image,
            psf.rasterise_many(paths, size=size).reshape(gy, gx, size, size),
            reference,
            float(estimate),
        )
        for i, (image, paths, reference, estimate) in enumerate(
            zip(images, batch.paths, sharp, estimates, strict=True)
        )
    ]


def _images(
    recording: Path, frame_ids: NDArray[np.int64], log_time_ns: NDArray[np.int64]
) -> list[NDArray[np.uint8]]:
    """The images of ``frame_ids`` (logged at ``log_time_ns``), in that order."""
    wanted = {int(f) for f in frame_ids}
    start, end = int(log_time_ns.min()), int(log_time_ns.max()) + 1
    found = [
        (frame_id, image)
        for frame_id, image in iter_images(recording, start_ns=start, end_ns=end)
        if frame_id in wanted
    ]
    read = [frame_id for frame_id, _ in found]
    if read != frame_ids.tolist():
        missing = sorted(wanted - set(read))
        what = f"no image of frames {missing[:5]}" if missing else "images out of frame-id order"
        raise RecordingError(f"{recording}: {what} between log times {start} and {end} ns")
    return [image for _, image in found]


def _sharp_images(batch: FrameBatch) -> list[NDArray[np.uint8] | None]:
    """Each frame's sharp reference: rendered, from the recording, or None."""
    if batch.sharp_file is not None:
        with closing(SharpReferences(batch.sharp_file)) as references:
            rendered = [references.get(int(f)) for f in batch.frame_ids]
        missing = [
            int(f) for f, image in zip(batch.frame_ids, rendered, strict=True) if image is None
        ]
        if missing:
            raise RecordingError(f"{batch.sharp_file}: no sharp reference of frame {missing[0]}")
        return list(rendered)
    if batch.sharp_ids is None or batch.sharp_log_time_ns is None:
        return [None] * len(batch.frame_ids)
    references = {}
    for frame_id, log_time in zip(batch.sharp_ids, batch.sharp_log_time_ns, strict=True):
        if int(frame_id) not in references:
            (image,) = _images(batch.recording, frame_id[None], log_time[None])
            references[int(frame_id)] = image
    return [references[int(f)] for f in batch.sharp_ids]


def encoded_frames(plan: SequencePlan, pool: BatchPool) -> EncodedFrames:
    """The plan's frames, encoded in batches on ``pool``, in order."""
    batches = frame_batches(plan)
    encoded = pool.map_in_order(encode_batch, ((batch,) for batch in batches))
    return EncodedFrames(batches[0].layout, itertools.chain.from_iterable(encoded))
