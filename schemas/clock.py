"""The time model's one clock map: ``t_host_s = rate · t_device_s + offset_s``.

Every stream of a recording has its own device clock; ``lbds sync`` maps each onto the rig
timeline (host seconds counted from the run's ``time_origin_ns``) with one such line, and a
simulated run's truth file holds the exact ones (``docs/architecture.md``, "Time"). Device
seconds are the device's native stamp converted with its nominal rate (:mod:`lbds.schemas.devices`).
"""

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class ClockMap:
    """A device clock on the host timeline: ``t_host_s = rate · t_device_s + offset_s``.

    Attributes:
        rate: host seconds per device second (1 ± the clock's frequency error).
        offset_s: host time of device time 0, seconds from the run's time origin.
    """

    rate: float
    offset_s: float

    def host_time(self, t_device_s: ArrayLike) -> NDArray[np.float64]:
        """Host seconds of device seconds, same shape."""
        return self.rate * np.asarray(t_device_s, dtype=np.float64) + self.offset_s

    def device_time(self, t_host_s: ArrayLike) -> NDArray[np.float64]:
        """Device seconds of host seconds, same shape."""
        return (np.asarray(t_host_s, dtype=np.float64) - self.offset_s) / self.rate

    def shifted(self, device_shift_s: float) -> "ClockMap":
        """The same clock for device times counted ``device_shift_s`` later (t' = t − shift)."""
        return ClockMap(rate=self.rate, offset_s=self.offset_s + self.rate * device_shift_s)

    def to_json(self) -> dict[str, float]:
        """``{"offset_s", "rate"}``, the form of sync results and truth files."""
        return {"offset_s": float(self.offset_s), "rate": float(self.rate)}

    @classmethod
    def from_json(cls, record: Mapping[str, Any]) -> Self:
        """The map of a sync result's or truth file's ``{"offset_s", "rate"}``."""
        return cls(rate=float(record["rate"]), offset_s=float(record["offset_s"]))
