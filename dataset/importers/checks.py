"""What an import takes from a source, checked sample by sample before it is written (pure).

Per stream (a source's topic or folder):

* images: one size all along, at least 1 × 1 pixels, and stamps that increase from frame to
  frame; anything else is refused (one line naming the stream and the frame);
* IMU samples and poses: stamps that never go back (a stream whose clock runs backwards is
  refused); a sample whose stamp repeats the previous one's is dropped and counted; a sample
  with a NaN or infinite value, or a physically impossible one (:data:`MAX_RATE_RAD_S`,
  :data:`MAX_ACCELERATION_M_S2`, :data:`MAX_POSITION_M`), is dropped and counted; a stream of
  which most samples are dropped is refused;
* every stamp: within what a recording holds (:data:`MAX_STAMP_NS`: ``builtin_interfaces/Time``
  has 32-bit seconds, MCAP's times are unsigned).

The counts become notes of the import's summary and its run record's ``imported_dropped``.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from lbds.dataset.importers.codecs import ImuSample, Pixels, PoseSample
from lbds.dataset.importers.sources import Event
from lbds.schemas.errors import InputError

#: The largest stamp a recording holds, ns (``builtin_interfaces/Time``: int32 seconds).
MAX_STAMP_NS = (2**31 - 1) * 1_000_000_000 + 999_999_999
#: Angular rates beyond this (rad/s, 160 turns a second) are no body's motion.
MAX_RATE_RAD_S = 1e3
#: Accelerations beyond this (m/s², 1000 g) are no body's motion.
MAX_ACCELERATION_M_S2 = 1e4
#: Positions beyond this (m, 15 Earth radii) are no tracked body's.
MAX_POSITION_M = 1e8
#: A stream of which more than this share is dropped for its values is refused.
MAX_BAD_SHARE = 0.5
#: Why a sample is dropped, by kind of stream (the keys of :attr:`StreamCheck.dropped`).
BAD_VALUES = {
    "imu": f"NaN, infinite or impossible values (|ω| > {MAX_RATE_RAD_S:g} rad/s or "
    f"|a| > {MAX_ACCELERATION_M_S2:g} m/s²)",
    "pose": f"NaN, infinite or impossible values (|p| > {MAX_POSITION_M:g} m, or no unit "
    "quaternion)",
}
REPEATED = "a stamp repeating the previous sample's"
_NOUN = {"image": "frame", "imu": "IMU sample", "pose": "pose", "orientation": "orientation"}


def check_stamp(stamp_ns: int, what: str) -> None:
    """Refuse a stamp a recording cannot hold (outside 0 … :data:`MAX_STAMP_NS`).

    Raises:
        InputError: naming ``what`` and the stamp.
    """
    if not 0 <= stamp_ns <= MAX_STAMP_NS:
        raise InputError(
            f"{what}: stamp {stamp_ns} ns is outside what a recording holds (0 to "
            f"{MAX_STAMP_NS} ns, 1970 to 2038)"
        )


def _finite_within(values: Sequence[float], limit: float) -> bool:
    """Whether ``values`` are finite with a norm of at most ``limit`` (NaN: False)."""
    return math.hypot(*values) <= limit  # inf or NaN in them: inf or NaN


def imu_values_ok(sample: ImuSample) -> bool:
    """Whether an IMU sample's values are finite and possible (module docstring)."""
    return (
        _finite_within(sample.angular_velocity, MAX_RATE_RAD_S)
        and _finite_within(sample.linear_acceleration, MAX_ACCELERATION_M_S2)
        and math.isfinite(math.hypot(*sample.orientation_xyzw))
    )


def pose_values_ok(sample: PoseSample) -> bool:
    """Whether a pose's position is finite and possible and its orientation a unit quaternion
    (module docstring)."""
    norm = math.hypot(*sample.orientation_xyzw)  # NaN or inf: outside the bounds
    return _finite_within(sample.position, MAX_POSITION_M) and 0.99 < norm < 1.01


@dataclass
class StreamCheck:
    """What one stream has shown so far.

    Attributes:
        kind: the events' kind (``image``, ``imu``, ``pose``, ``orientation``).
        topic: the source stream.
        seen: samples the source gave.
        last_ns: the stamp of the last sample kept (-1 before the first).
        size: (width, height) of the first frame (images only).
        dropped: why → how many samples were dropped.
    """

    kind: str
    topic: str
    seen: int = 0
    last_ns: int = -1
    size: tuple[int, int] | None = None
    dropped: dict[str, int] = field(default_factory=dict)

    def drop(self, why: str) -> bool:
        self.dropped[why] = self.dropped.get(why, 0) + 1
        return False


class SampleChecks:
    """The checks of every stream of one import (module docstring).

    Args:
        source: the source's path, for messages.
    """

    def __init__(self, source: str) -> None:
        self.source = source
        self.streams: dict[tuple[str, str], StreamCheck] = {}

    def keep(self, event: Event) -> bool:
        """Whether to write ``event`` (False: dropped and counted).

        Raises:
            InputError: a frame of another size than its stream's first, or of no pixels; a
                stamp that does not increase (frames) or goes back (other samples); a stamp a
                recording cannot hold.
        """
        key = (event.kind, event.topic)
        stream = self.streams.get(key) or self.streams.setdefault(key, StreamCheck(*key))
        stream.seen += 1
        stamp, sample = event.stamp_ns, event.sample
        if not (0 <= stamp <= MAX_STAMP_NS and 0 <= event.log_time_ns <= MAX_STAMP_NS):
            check_stamp(stamp, self._what(stream))
            check_stamp(event.log_time_ns, f"{self._what(stream)}: its receive time")
        if isinstance(sample, Pixels):
            self._frame(stream, sample)
        if stamp <= stream.last_ns and (stamp < stream.last_ns or event.kind == "image"):
            same = stamp == stream.last_ns
            raise InputError(
                f"{self._what(stream)}: its stamp {stamp / 1e9:.9f} s is "
                f"{'the same as' if same else 'before'} the previous {_NOUN[event.kind]}'s "
                f"({stream.last_ns / 1e9:.9f} s); a stream's stamps must increase ("
                f"{'a clock that does not run' if same else 'a clock running backwards'}, or "
                "samples out of order)"
            )
        if stamp == stream.last_ns and event.kind != "orientation":
            return stream.drop(REPEATED)
        if isinstance(sample, ImuSample) and not imu_values_ok(sample):
            return stream.drop(BAD_VALUES["imu"])
        if isinstance(sample, PoseSample) and not pose_values_ok(sample):
            return stream.drop(BAD_VALUES["pose"])
        stream.last_ns = stamp
        return True

    def _what(self, stream: StreamCheck) -> str:
        """The sample just seen, for messages (``SOURCE: TOPIC: IMU sample 12``)."""
        return f"{self.source}: {stream.topic}: {_NOUN[stream.kind]} {stream.seen}"

    def _frame(self, stream: StreamCheck, pixels: Pixels) -> None:
        size = (pixels.width, pixels.height)
        if pixels.width <= 0 or pixels.height <= 0:
            raise InputError(
                f"{self._what(stream)} is {size[0]}×{size[1]} pixels; a frame has at least one"
            )
        if stream.size is None:
            stream.size = size
        elif size != stream.size:
            raise InputError(
                f"{self._what(stream)} is {size[0]}×{size[1]} pixels, the frames before it "
                f"{stream.size[0]}×{stream.size[1]}; a camera stream keeps one image size"
            )

    def finish(self) -> None:
        """Refuse a stream of which most samples were dropped (:data:`MAX_BAD_SHARE`).

        Raises:
            InputError: naming the stream, the count and the commonest reason.
        """
        for stream in self.streams.values():
            dropped = sum(stream.dropped.values())
            if dropped > MAX_BAD_SHARE * stream.seen:
                why = max(stream.dropped, key=lambda reason: stream.dropped[reason])
                raise InputError(
                    f"{self.source}: {stream.topic}: {dropped} of {stream.seen} "
                    f"{_NOUN[stream.kind]}s dropped, {stream.dropped[why]} for {why}; too few "
                    "are left to import"
                )

    def notes(self) -> list[str]:
        """One line per stream and reason of what was dropped."""
        return [
            f"{stream.topic}: {count} of {stream.seen} {_NOUN[stream.kind]}s dropped: {why}"
            for stream in self.streams.values()
            for why, count in stream.dropped.items()
        ]

    def dropped(self) -> dict[str, dict[str, int]]:
        """Source stream → why → samples dropped (streams that dropped none left out)."""
        found: dict[str, dict[str, int]] = {}
        for stream in self.streams.values():
            if stream.dropped:
                found.setdefault(stream.topic, {}).update(stream.dropped)
        return found
