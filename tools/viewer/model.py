"""What the viewer shows of a file, whatever its kind: sequences of frames with motion beside them.

A recording is one sequence; a split has many. :class:`Source` is the interface the server uses;
:mod:`.recording_source` and :mod:`.split_source` implement it.
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import LbdsError
from lbds.tools.viewer.series import FloatArray, Stream

Which = Literal["blurred", "sharp"]


class ViewerError(LbdsError):
    """A request the viewer cannot answer (unknown sequence, frame out of range, bad option).

    Args:
        message: one line.
        status: the HTTP status it is answered with (None: the server's choice, 400 or 404).
    """

    def __init__(self, message: str, *, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class ChartEntry:
    """One stream's quantity in a chart: ``stream``'s column ``column``, labelled per axis."""

    stream: str
    column: str
    labels: tuple[str, ...]


@dataclass(frozen=True)
class Chart:
    """A plot of several streams' quantities on one time axis.

    Attributes:
        id: short name used by the page (``angle``, ``rate``, …).
        title: shown above the plot.
        unit: of the plotted values (after ``scale``).
        entries: what is plotted.
        scale: factor from the stored values to the plotted ones (rad → deg: 180/π).
    """

    id: str
    title: str
    unit: str
    entries: tuple[ChartEntry, ...]
    scale: float = 1.0

    def labels(self) -> list[str]:
        return [label for entry in self.entries for label in entry.labels]


@dataclass
class SequenceData:
    """One sequence as the page shows it.

    Attributes:
        name: the sequence's name (a recording's file stem).
        exposure: (N, 2) exposure start and end of every frame, seconds on the rig timeline.
        streams: the motion streams by name.
        charts: the plots of the whole sequence.
        exposure_charts: the small plots of one frame's exposure.
        image_size: (width, height) of the frames.
        attrs: facts shown in the sequence's header (scene, speed, exposure, …).
        blur: per-frame blur measures by name, (N,) pixels (split: blur_px, blur_estimate_px).
        has_sharp: the sequence has sharp reference frames.
        has_truth_corners: the sequence has ground-truth corners.
        exposure_source: where the exposure windows come from (shown on the page).
    """

    name: str
    exposure: FloatArray
    streams: dict[str, Stream]
    charts: list[Chart]
    exposure_charts: list[Chart]
    image_size: tuple[int, int]
    attrs: dict[str, Any] = field(default_factory=dict)
    blur: dict[str, FloatArray] = field(default_factory=dict)
    has_sharp: bool = False
    has_truth_corners: bool = False
    exposure_source: str = ""

    @property
    def frames(self) -> int:
        return int(self.exposure.shape[0])

    def check_index(self, index: int) -> int:
        """The index if it names a frame, else :class:`ViewerError`."""
        if not 0 <= index < self.frames:
            raise ViewerError(
                f"frame {index} out of range: sequence {self.name} has {self.frames} frames"
            )
        return index

    def t_range(self) -> tuple[float, float]:
        """First to last instant of the frames and the streams, seconds."""
        starts = [float(self.exposure[:, 0].min())] if self.frames else []
        ends = [float(self.exposure[:, 1].max())] if self.frames else []
        for stream in self.streams.values():
            if stream.t.size:
                starts.append(float(stream.t[0]))
                ends.append(float(stream.t[-1]))
        if not starts:
            return 0.0, 1.0
        lo, hi = min(starts), max(ends)
        return (lo, hi) if hi > lo else (lo, lo + 1.0)


@dataclass(frozen=True)
class Psf:
    """The PSF grid of one frame: kernels (Gy, Gx, kh, kw), centres (Gy, Gx, 2), its origin."""

    kernels: NDArray[np.float32]
    centers: NDArray[np.floating[Any]]
    source: str
    blur_px: float


class Source(ABC):
    """A file the viewer shows.

    Attributes:
        kind: ``"recording"`` or ``"split"``.
        path: the file.
        notes: remarks for the page's header (missing sync, streams without data, …).
    """

    kind: str
    path: Path
    notes: list[str]

    @abstractmethod
    def sequence_names(self) -> list[str]:
        """The sequences in order."""

    @abstractmethod
    def sequence(self, name: str) -> SequenceData:
        """One sequence (built once and kept)."""

    @abstractmethod
    def image(self, name: str, index: int, which: Which) -> NDArray[np.uint8]:
        """A frame, decoded now: (H, W) or (H, W, 3) uint8."""

    @abstractmethod
    def psf(self, name: str, index: int) -> Psf | None:
        """The frame's PSF grid, or None where the file has none."""

    @abstractmethod
    def truth_corners(self, name: str, index: int) -> NDArray[np.float64] | None:
        """The frame's ground-truth corners (M, 2) pixel (x, y), or None where there are none."""

    @abstractmethod
    def attrs(self) -> dict[str, Any]:
        """Facts about the file for the page's header."""

    def close(self) -> None:  # noqa: B027  (optional for implementations)
        """Release the file."""
