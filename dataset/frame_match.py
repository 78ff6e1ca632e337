"""Camera frames matched by frame id: each image with its ``/camera/frame_info``.

The recorder's contract: an image's MCAP ``sequence`` is the camera's frame id, and its
``CameraFrameInfo`` carries the same ``frame_id``. A recovered recording (``lbds recover`` of a
truncated file) can end with an image whose frame info was in the lost chunk, or the reverse, and
a camera or a recorder can drop a frame in the middle. So sync and export pair images with frame
info by id, never by position, and leave out (and count) every frame that lacks one of the two.
A frame id that occurs more than once on either side is ambiguous and left out too.

Consecutive frames of the camera's sequence are those whose ids differ by one
(:func:`consecutive`): a pair across a missing frame spans two frame periods and must not be
compared with a prediction over one.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import IntArray

#: Frame ids listed in a note before it says "…".
NOTE_IDS = 8


@dataclass(frozen=True)
class FrameMatch:
    """Frame info and images paired by frame id.

    Attributes:
        frame_ids: (K,) ids that have exactly one frame info and one image, ascending.
        info_index: (K,) row of each of those frames in the frame-info arrays.
        info_without_image: ids with frame info but no image, ascending.
        image_without_info: ids with an image but no frame info, ascending.
        repeated: ids that occur more than once in the frame info or the images, ascending.
    """

    frame_ids: IntArray
    info_index: NDArray[np.intp]
    info_without_image: IntArray
    image_without_info: IntArray
    repeated: IntArray

    @property
    def left_out(self) -> int:
        """Frames seen on either side but not matched."""
        return int(self.info_without_image.size + self.image_without_info.size + self.repeated.size)

    def notes(self) -> list[str]:
        """One line per kind of left-out frame (empty when every frame matched)."""
        out = []
        for ids, what in (
            (self.info_without_image, "frame info but no image"),
            (self.image_without_info, "an image but no frame info"),
            (self.repeated, "an id that repeats"),
        ):
            if ids.size:
                frames = "1 frame" if ids.size == 1 else f"{ids.size} frames"
                out.append(f"left out {frames} with {what} (frame ids {_id_list(ids)})")
        return out


def _id_list(ids: IntArray) -> str:
    shown = ", ".join(str(int(i)) for i in ids[:NOTE_IDS])
    return shown + (", …" if ids.size > NOTE_IDS else "")


def match_frames(info_ids: ArrayLike, image_ids: ArrayLike) -> FrameMatch:
    """Pair frame-info rows with images by frame id.

    Args:
        info_ids: (N,) ``frame_id`` of each ``/camera/frame_info`` message, in any order.
        image_ids: (M,) MCAP ``sequence`` of each ``/camera/image_raw`` message.

    Returns:
        The matched frames in ascending frame id and the ids left out.
    """
    info = np.asarray(info_ids, dtype=np.int64).reshape(-1)
    images = np.asarray(image_ids, dtype=np.int64).reshape(-1)
    info_unique, info_first, info_counts = np.unique(info, return_index=True, return_counts=True)
    image_unique, image_counts = np.unique(images, return_counts=True)
    repeated = np.union1d(info_unique[info_counts > 1], image_unique[image_counts > 1])
    once_info = np.setdiff1d(info_unique, repeated, assume_unique=True)
    once_image = np.setdiff1d(image_unique, repeated, assume_unique=True)
    both = np.intersect1d(once_info, once_image, assume_unique=True)
    index = info_first[np.searchsorted(info_unique, both)]
    return FrameMatch(
        frame_ids=both,
        info_index=index.astype(np.intp),
        info_without_image=np.setdiff1d(once_info, once_image, assume_unique=True),
        image_without_info=np.setdiff1d(once_image, once_info, assume_unique=True),
        repeated=repeated,
    )


def consecutive(frame_ids: ArrayLike) -> NDArray[np.bool_]:
    """(K − 1,) True where frame ``i + 1`` directly follows frame ``i`` in the camera's sequence."""
    ids = np.asarray(frame_ids, dtype=np.int64).reshape(-1)
    return np.asarray(np.diff(ids) == 1, dtype=bool)
