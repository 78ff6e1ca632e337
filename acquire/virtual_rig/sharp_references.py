"""A simulated free-running run's sharp references: ``run.truth.sharp.h5`` beside ``run.mcap``.

``lbds simulate`` renders, for every frame of a free-running camera, the scene at the middle of
that frame's exposure without blur (:func:`lbds.acquire.virtual_rig.simulate.render_frame`);
``lbds export`` puts them in the split as ``frames/sharp`` of the robot's sequences, so PSNR, SSIM
and NCC exist there too. The file: ``sharp`` (N, H, W) uint8, one gzip chunk per frame, and
``frame_id`` (N,) int64, the camera's frame id of each. Written to a hidden temporary file and
renamed when complete, as every output of lbds.
"""

import os
from pathlib import Path

import h5py
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import RecordingError
from lbds.schemas.outputs import new_temporary


def sharp_path(recording: Path) -> Path:
    """``run.truth.sharp.h5`` beside ``run.mcap``."""
    stem = recording.with_suffix("")
    return stem.with_name(stem.name + ".truth.sharp.h5")


class SharpReferenceWriter:
    """Appends sharp references one frame at a time; :meth:`finish` renames the file.

    Its temporary file's name is put in ``made`` before the file exists (so that a caller
    removing every path of ``made`` after a signal leaves nothing behind).
    """

    def __init__(
        self, path: Path, *, count: int, height: int, width: int, made: list[Path] | None = None
    ) -> None:
        self.path = path
        self._partial = new_temporary(path, made=[] if made is None else made)
        self._file = h5py.File(self._partial, "w")
        self._sharp = self._file.create_dataset(
            "sharp", shape=(count, height, width), maxshape=(None, height, width),
            dtype=np.uint8, chunks=(1, height, width), compression="gzip", compression_opts=1,
        )  # fmt: skip
        self._ids = self._file.create_dataset("frame_id", shape=(count,), maxshape=(None,),
                                              dtype=np.int64)  # fmt: skip
        self._shape = (height, width)
        self.written = 0

    def append(self, frame_id: int, data: bytes) -> None:
        """One frame's mono8 bytes (H · W of them)."""
        if self.written == self._sharp.shape[0]:
            self._sharp.resize(self.written + 1, axis=0)
            self._ids.resize(self.written + 1, axis=0)
        self._sharp[self.written] = np.frombuffer(data, dtype=np.uint8).reshape(self._shape)
        self._ids[self.written] = frame_id
        self.written += 1

    def finish(self) -> None:
        """Trim to the frames written, close, and rename to :attr:`path`."""
        self._sharp.resize(self.written, axis=0)
        self._ids.resize(self.written, axis=0)
        self._file.close()
        os.replace(self._partial, self.path)

    def abort(self) -> None:
        """Close and remove the temporary file."""
        self._file.close()
        self._partial.unlink(missing_ok=True)


class SharpReferences:
    """Read side: the sharp reference of a frame id, or None where the file has none.

    Use it in ``with contextlib.closing(SharpReferences(path)) as references``.
    """

    def __init__(self, path: Path) -> None:
        try:
            self._file = h5py.File(path, "r")
            self._index = {int(f): i for i, f in enumerate(self._file["frame_id"][()])}
            self._sharp = self._file["sharp"]
        except (OSError, KeyError) as err:
            raise RecordingError(
                f"{path}: not a sharp-reference file of lbds simulate ({err}); remove it or "
                "simulate the run again"
            ) from err

    def has(self, frame_id: int) -> bool:
        return int(frame_id) in self._index

    def get(self, frame_id: int) -> NDArray[np.uint8] | None:
        index = self._index.get(int(frame_id))
        return None if index is None else np.asarray(self._sharp[index])

    def close(self) -> None:
        self._file.close()
