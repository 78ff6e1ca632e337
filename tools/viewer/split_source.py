"""A benchmark split (HDF5) for the viewer: sequences, frames, PSFs and ground-truth corners.

Everything is read lazily through :mod:`lbds.dataset.split`: a sequence's motion and per-frame
numbers when it is first shown, an image or a kernel grid when the page asks for it.
"""

import logging
import threading
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.split import Split, open_split
from lbds.schemas.errors import SplitError
from lbds.tools.viewer.model import Chart, ChartEntry, Psf, SequenceData, Source, ViewerError, Which
from lbds.tools.viewer.series import Stream, spread_duplicates

log = logging.getLogger(__name__)

#: At most this many motion plots per sequence (one per stream and float field).
MAX_CHARTS = 8
#: Fields with more columns than this are not plotted.
MAX_COLUMNS = 4
#: Small plots beside the frame (the first streams' fields: fog angle, imu rates, …).
MAX_EXPOSURE_CHARTS = 3
BLUR_STREAM = "frames"


class SplitSource(Source):
    """A split file.

    Args:
        path: the ``.h5``.

    Raises:
        SplitError: missing, not HDF5, not a split, or without sequences.
    """

    kind = "split"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.notes: list[str] = []
        self._split: Split = open_split(self.path)
        self._lock = threading.Lock()
        self._sequences: dict[str, SequenceData] = {}
        names = list(self._split.sequences)
        if not names:
            self._split.close()
            raise SplitError(f"{self.path}: a split without sequences; nothing to show")
        self._names = names
        self.sequence(names[0])  # read the first now, so that a broken file fails before serving

    def sequence_names(self) -> list[str]:
        return list(self._names)

    def _raw(self, name: str) -> Any:
        try:
            return self._split.sequences[name]
        except KeyError as err:
            raise ViewerError(
                f"{self.path}: no sequence {name!r}; it has {', '.join(self._names)}"
            ) from err

    def sequence(self, name: str) -> SequenceData:
        name = name or self._names[0]
        with self._lock:
            cached = self._sequences.get(name)
            if cached is not None:
                return cached
            seq = self._raw(name)
            try:
                data = self._build(name, seq)
            except (KeyError, OSError) as err:
                raise SplitError(
                    f"{self.path}: sequence {name} is incomplete ({err}); check the file with "
                    f"`lbds validate {self.path}`"
                ) from err
            self._sequences[name] = data
            return data

    def _build(self, name: str, seq: Any) -> SequenceData:
        exposure = np.asarray(seq.t_exposure, dtype=float)
        streams: dict[str, Stream] = {}
        charts: list[Chart] = []
        for stream_name in seq.streams:
            group = seq.group["motion"][stream_name]
            t = spread_duplicates(np.asarray(group["t"][()], dtype=float))
            columns: dict[str, NDArray[np.float64]] = {}
            for field_name, ds in group.items():
                if field_name == "t" or ds.dtype.kind != "f":
                    continue
                values = np.asarray(ds[()], dtype=float).reshape(t.size, -1)
                if values.shape[1] > MAX_COLUMNS:
                    continue
                columns[field_name] = values
                labels = (
                    (field_name,)
                    if values.shape[1] == 1
                    else tuple(f"{field_name}[{i}]" for i in range(values.shape[1]))
                )
                if len(charts) < MAX_CHARTS:
                    charts.append(
                        Chart(
                            f"{stream_name}.{field_name}",
                            f"{stream_name} / {field_name}",
                            "",
                            (ChartEntry(stream_name, field_name, labels),),
                        )
                    )
            streams[stream_name] = Stream(stream_name, t, columns)
        blur = {
            key: np.asarray(seq.dataset(f"frames/{key}")[()], dtype=float)
            for key in ("blur_px", "blur_estimate_px")
        }
        exposure_charts = charts[:MAX_EXPOSURE_CHARTS]
        mid = exposure.mean(axis=1)
        order = np.argsort(mid, kind="stable")
        streams[BLUR_STREAM] = Stream(
            BLUR_STREAM,
            spread_duplicates(mid[order]),
            {"blur": np.stack([blur["blur_px"], blur["blur_estimate_px"]], axis=1)[order]},
        )
        charts.insert(
            0,
            Chart(
                "blur",
                "blur per frame",
                "px",
                (ChartEntry(BLUR_STREAM, "blur", ("blur_px (PSF)", "blur_estimate_px (§3.3)")),),
            ),
        )
        blurred = seq.dataset("frames/blurred")
        attrs = dict(seq.attrs)
        attrs["frames"] = int(exposure.shape[0])
        return SequenceData(
            name=name,
            exposure=exposure,
            streams=streams,
            charts=charts,
            exposure_charts=exposure_charts,
            image_size=(int(blurred.shape[2]), int(blurred.shape[1])),
            attrs=attrs,
            blur=blur,
            has_sharp=bool(seq.has_sharp),
            has_truth_corners=True,
            exposure_source="frames/t_exposure of the split",
        )

    def image(self, name: str, index: int, which: Which) -> NDArray[np.uint8]:
        data = self.sequence(name)
        data.check_index(index)
        if which == "sharp" and not data.has_sharp:
            raise ViewerError(f"{self.path}: sequence {data.name} has no sharp reference frames")
        with self._lock:
            ds = self._raw(data.name).dataset(f"frames/{which}")
            return np.asarray(ds[index], dtype=np.uint8)

    def psf(self, name: str, index: int) -> Psf | None:
        data = self.sequence(name)
        data.check_index(index)
        with self._lock:
            seq = self._raw(data.name)
            kernels = np.asarray(seq.dataset("psf/kernels")[index], dtype=np.float32)
            centers = np.asarray(seq.dataset("psf/centers")[()])
        return Psf(kernels, centers, "psf/kernels of the split", float(data.blur["blur_px"][index]))

    def truth_corners(self, name: str, index: int) -> NDArray[np.float64] | None:
        data = self.sequence(name)
        data.check_index(index)
        with self._lock:
            seq = self._raw(data.name)
            offsets = seq.dataset("corners/offsets")
            lo, hi = int(offsets[index]), int(offsets[index + 1])
            return np.asarray(seq.dataset("corners/points")[lo:hi], dtype=float).reshape(-1, 2)

    def attrs(self) -> dict[str, Any]:
        root = self._split.attrs
        return {k: root[k] for k in ("split", "source", "description", "created") if k in root}

    def close(self) -> None:
        self._split.close()
