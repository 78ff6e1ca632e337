"""Device clocks and host receive latency of the virtual rig.

Every device counts time on its own oscillator. The recorder stamps each sample when the host
receives it, which is always later than the event by a one-sided, jittery latency. Both are drawn
here; the truth file keeps the exact clock maps that ``lbds sync`` has to recover.
"""

from dataclasses import dataclass

import numpy as np

from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap


def draw_clock(
    rng: np.random.Generator, *, device_time_at_origin_s: float, drift_ppm: float
) -> ClockMap:
    """A clock that read ``device_time_at_origin_s`` at host time 0 and runs off by a drift.

    Args:
        drift_ppm: standard deviation of the frequency error, parts per million.
    """
    rate = 1.0 + rng.normal(0.0, drift_ppm) * 1e-6
    return ClockMap(rate=rate, offset_s=-rate * device_time_at_origin_s)


@dataclass(frozen=True)
class Latency:
    """One-sided receive latency: a fixed minimum plus exponential jitter and rare spikes.

    Args:
        min_s: the shortest path from the event to the host stamp (transmission, transfer).
        jitter_s: mean of the exponential part (scheduling, interrupts).
        poll_s: if > 0, the host only sees data at instants on a grid of this period (a USB
            serial adapter's latency timer); samples waiting for the same poll share its stamp.
        spike_probability / spike_s: occasional long delays (a busy OS), exponential with mean
            ``spike_s``.
    """

    min_s: float
    jitter_s: float
    poll_s: float = 0.0
    spike_probability: float = 0.002
    spike_s: float = 0.004

    def receive_times(self, rng: np.random.Generator, t_event_s: FloatArray) -> FloatArray:
        """Host receive times of events at ``t_event_s`` (sorted), (N,), never decreasing."""
        t = np.asarray(t_event_s, dtype=float) + self.min_s
        n = t.shape[0]
        if self.poll_s > 0:
            phase = rng.uniform(0.0, self.poll_s)
            poll = np.ceil((t - phase) / self.poll_s)
            _, first, inverse = np.unique(poll, return_index=True, return_inverse=True)
            per_poll = np.asarray(rng.exponential(self.jitter_s, size=len(first)))
            t = poll * self.poll_s + phase + per_poll[inverse]
        else:
            t = t + rng.exponential(self.jitter_s, size=n)
        spikes = rng.random(size=n) < self.spike_probability
        t[spikes] += rng.exponential(self.spike_s, size=int(np.count_nonzero(spikes)))
        return np.maximum.accumulate(t)  # a stream is read in order
