"""The one small interface every device backend implements, and the registry of backends.

Like python-can's ``BusABC`` and its ``interfaces``: a backend is a class registered under a
name, chosen by the ``backend:`` key of a device in the rig file, and driven by the recorder
through four calls: ``open``, ``read`` (with a timeout), ``close`` and ``describe``.

A backend turns what its transport delivers (bytes from a serial port, datagrams, camera buffers)
into :class:`Sample` objects through a codec that knows nothing about transports, so every codec
is tested on bytes alone. Each sample carries the host receive time (integer ns, taken as close to
the wire as the OS allows) and the device's own time.
"""

import logging
import struct
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, replace
from fractions import Fraction
from functools import cache
from typing import Any, ClassVar, TypeVar

from lbds.schemas.cdr import encode
from lbds.schemas.errors import ConfigError, DeviceError
from lbds.schemas.topics import Topic

log = logging.getLogger(__name__)


@cache
def _ns_per_tick(rate_hz: float) -> tuple[int, int]:
    """1 s / ``rate_hz`` in ns as an exact fraction (numerator, denominator)."""
    ns = Fraction(1_000_000_000) / Fraction(str(rate_hz))
    return ns.numerator, ns.denominator


def ticks_to_ns(ticks: int, rate_hz: float) -> int:
    """Device ticks of a nominal rate (Hz, as the spec or camera states it) → integer ns,
    exactly (no float error), rounded half up."""
    numerator, denominator = _ns_per_tick(rate_hz)
    return (int(ticks) * numerator + denominator // 2) // denominator


def host_now_ns() -> int:
    """The recorder's one host clock: CLOCK_REALTIME in integer nanoseconds.

    Kernel socket timestamps (SO_TIMESTAMPNS) and GenICam system timestamps use the same clock.
    """
    return time.time_ns()


@dataclass(frozen=True)
class Sample:
    """One message for the writer, with both stamps.

    A backend makes it with ``message``; :meth:`encoded` adds its CDR bytes where it is made (a
    device's own process, a camera's reader thread), so the one writer only appends bytes.

    Attributes:
        topic: where it goes.
        message: the message as a dict shaped like the topic's ``.msg`` definition (None once
            only its bytes travel on, see :meth:`encoded`).
        host_ns: host receive time (becomes MCAP ``log_time``).
        device_ns: device time converted with the nominal rate (becomes ``publish_time``).
        sequence: the device's own sequence number (counter, frame id), for MCAP ``sequence``.
        cdr: the message's CDR bytes (None until :meth:`encoded`).
    """

    topic: Topic
    message: dict[str, Any] | None
    host_ns: int
    device_ns: int
    sequence: int = 0
    cdr: bytes | None = None

    def __post_init__(self) -> None:
        if self.message is None and self.cdr is None:
            raise ValueError(f"a {self.topic.name} sample needs its message or its CDR bytes")

    def encoded(self, *, keep_message: bool = False) -> "Sample":
        """This sample with its CDR bytes, and its message dict only if ``keep_message``.

        Raises:
            DeviceError: the backend built a message its type cannot hold (a backend bug).
        """
        data = self.cdr
        if data is None:
            assert self.message is not None
            try:
                data = encode(self.topic.type_name, self.message)
            except (KeyError, TypeError, ValueError, struct.error) as err:
                raise DeviceError(
                    f"{self.topic.name}: a sample does not encode as {self.topic.type_name} "
                    f"({type(err).__name__}: {err})"
                ) from err
        return replace(self, message=self.message if keep_message else None, cdr=data)

    @property
    def nbytes(self) -> int:
        """Its CDR bytes' length (0 before :meth:`encoded`)."""
        return 0 if self.cdr is None else len(self.cdr)


@dataclass
class DeviceCounters:
    """What a device delivered, what the device or its link lost, and what the host dropped.

    The first group is the device's side: sequence gaps, checksums, incomplete frames, garbage.
    ``kernel_dropped`` and ``driver_overruns`` are the recorder's side: data that reached the
    host and was dropped because lbds did not take it in time (a full socket receive buffer, a
    serial driver's overrun). Gaps that such drops explain are not counted in ``device_lost``
    where the backend can tell (datagrams; serial overruns count bytes, not frames).
    ``host_drops`` says where the host-side count comes from (``"SO_RXQ_OVFL"``,
    ``"TIOCGICOUNT"``) or ``"not exposed"`` (pseudo-terminals, drivers without the counters).
    """

    samples: int = 0
    device_lost: int = 0  # gaps in the device's sequence numbers (less host drops, see above)
    bad_checksums: int = 0
    incomplete_frames: int = 0
    garbage_bytes: int = 0  # bytes skipped while resynchronising
    malformed: int = 0  # undecodable packets / frames (unknown ids, wrong sizes)
    kernel_dropped: int = 0  # datagrams the kernel dropped from the full receive buffer
    driver_overruns: int = 0  # serial overruns (UART FIFO + tty buffer) since the first open
    host_drops: str = "not exposed"

    def as_dict(self) -> dict[str, int | str]:
        return dict(self.__dict__)


class Device(ABC):
    """A device backend.

    Args:
        name: the device's name in the rig file (e.g. ``"fog"``).
        config: its settings from the rig file (everything but ``backend``).
    """

    #: The registry name, set by :func:`register`.
    backend: ClassVar[str] = ""
    #: The recorder reads it in a process of its own (:mod:`lbds.acquire.device_process`):
    #: backends that receive many small samples and would lose them to a busy recorder.
    own_process: ClassVar[bool] = False

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        self.name = name
        self.config = config
        self.counters = DeviceCounters()

    @abstractmethod
    def open(self) -> None:
        """Connect and configure the device; raise ``DeviceError`` if it cannot be reached."""

    @abstractmethod
    def read(self, timeout_s: float) -> list[Sample]:
        """Samples that arrived within ``timeout_s`` (maybe none); never blocks longer.

        Raises ``DeviceError`` when the device has vanished (the recorder reopens it).
        """

    @abstractmethod
    def close(self) -> None:
        """Stop the device's stream and release the transport; safe to call twice."""

    def describe(self) -> dict[str, Any]:
        """What the rig record stores of this device (model, firmware, rates, gain scales …)."""
        return {"backend": self.backend, **self.config}

    def drain(self) -> list[Sample]:
        """Close it, returning what it received but :meth:`read` had not returned yet.

        The recorder's call once it stops reading; a backend that hands samples over as they
        come has nothing held (the default: it just closes).
        """
        self.close()
        return []

    def shutdown(self) -> None:
        """Close it for good: also ends what outlives a close (its reading process, if any)."""
        self.close()

    def set_exposure(
        self, exposure_s: float, *, gain_db: float | None = None
    ) -> tuple[float, float | None]:
        """Set a camera's exposure (and gain) for the frames it starts from now on.

        Only cameras implement it (the recorder's adaptive exposure); their ``describe()``
        then reports ``exposure_range_s`` and ``gain_range_db`` (None: no gain). Each frame's
        ``/camera/frame_info`` carries the exposure and gain it was taken with.

        Args:
            exposure_s: the exposure, seconds (the camera rounds it to its own steps).
            gain_db: the gain, dB; None leaves it.

        Returns:
            The exposure and gain as the camera took them (gain None when it has none).

        Raises:
            ConfigError: the device is no camera whose exposure lbds can set.
            DeviceError: the camera is not open or refused the value.
        """
        raise ConfigError(f"device {self.name!r} ({self.backend}) cannot set an exposure")


DeviceType = TypeVar("DeviceType", bound=type[Device])
BACKENDS: dict[str, type[Device]] = {}


def register(name: str) -> Callable[[DeviceType], DeviceType]:
    """Class decorator: make a backend available under ``name``."""

    def decorate(cls: DeviceType) -> DeviceType:
        cls.backend = name
        BACKENDS[name] = cls
        return cls

    return decorate


def create(name: str, config: dict[str, Any], *, own_process: bool = False) -> Device:
    """The backend a rig-file entry asks for, e.g. ``{"backend": "gx1", "port": ...}``.

    With ``own_process``, a backend whose class sets ``own_process`` is read in a child process
    (:class:`lbds.acquire.device_process.ProcessDevice`; the recorder's choice).
    """
    settings = dict(config)
    backend = settings.pop("backend", None)
    if backend not in BACKENDS:
        known = ", ".join(sorted(BACKENDS)) or "none registered"
        raise ConfigError(f"device {name!r}: unknown backend {backend!r} (known: {known})")
    try:
        device = BACKENDS[backend](name, settings)
    except (TypeError, ValueError, KeyError) as err:  # e.g. ``baud: fast``, a missing ``port``
        detail = f"missing setting {err}" if isinstance(err, KeyError) else str(err)
        raise ConfigError(
            f"device {name!r} ({backend}): bad settings ({detail}); fix them in the rig file"
        ) from err
    if own_process and device.own_process:
        from lbds.acquire.device_process import ProcessDevice

        return ProcessDevice(device)
    return device
