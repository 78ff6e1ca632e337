"""The recorder's one queue between the device readers and the writer, bounded in bytes.

A sample count says little when a camera frame is a megabyte and a FOG sample 77 bytes: the
bound is on the CDR bytes held, so a minute of sensor samples fits as well as a few seconds of
frames, and a reader never waits (a sample that does not fit is refused, and counted by the
reader as the recorder's loss).
"""

import collections
import threading

from lbds.acquire.device import Sample

#: What the queue may hold: about 6 s of a 1280×960 Mono8 camera at 60 fps beside the sensors.
DEFAULT_MAX_BYTES = 512 * 1024 * 1024


class QueueFullError(Exception):
    """The sample would take the queue over its byte bound."""


class SampleQueue:
    """First in, first out; :meth:`put_nowait` never blocks, :meth:`get` waits up to a timeout.

    Args:
        max_bytes: the bound on the CDR bytes held; a sample larger than the whole bound is
            still taken into an empty queue (it is refused only when others are waiting).
    """

    def __init__(self, *, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        self.max_bytes = max_bytes
        self.bytes_held = 0
        self._items: collections.deque[Sample] = collections.deque()
        self._ready = threading.Condition()

    def put_nowait(self, sample: Sample) -> None:
        """Append ``sample``.

        Raises:
            QueueFullError: it would take the queue over ``max_bytes``.
        """
        with self._ready:
            if self._items and self.bytes_held + sample.nbytes > self.max_bytes:
                raise QueueFullError
            self._items.append(sample)
            self.bytes_held += sample.nbytes
            self._ready.notify()

    def get(self, timeout_s: float) -> Sample | None:
        """The oldest sample, waiting up to ``timeout_s`` for one (None: none came)."""
        with self._ready:
            if not self._items and not self._ready.wait_for(lambda: bool(self._items), timeout_s):
                return None
            sample = self._items.popleft()
            self.bytes_held -= sample.nbytes
            return sample

    def empty(self) -> bool:
        with self._ready:
            return not self._items
