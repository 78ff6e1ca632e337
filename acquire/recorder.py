"""``lbds record``: read every device of a rig and write one MCAP recording, losing nothing.

One reader thread per device puts samples, encoded to CDR where they are made (a device's own
process, or the reader thread), into one queue bounded in bytes without ever waiting (a full queue
would be a recorder-side loss, counted and reported, never silent); the calling thread is the one
writer that owns the MCAP file, and only appends those bytes. Once a second it writes a
``/diagnostics`` message per device: its rate, what the device or its link lost (sequence gaps, bad
checksums, incomplete frames) and what the recorder lost (which must stay zero: samples its queue
could not take, datagrams the kernel dropped from a full socket buffer, serial driver overruns). A
device that vanishes is closed, reported and reopened while the others keep recording.

With ``adaptive_exposure`` (a blur limit in pixels) the gyros' readers
also hand each sample, as it arrives, to :class:`lbds.acquire.adaptive_exposure.AdaptiveExposure`,
whose thread sets the camera's exposure and gain from them from the moment the camera has opened;
each frame's ``/camera/frame_info`` carries the exposure it was taken with, and ``lbds.run`` the
controller's settings.
"""

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lbds.acquire import backends, messages
from lbds.acquire.adaptive_exposure import AdaptiveExposure, controllable_camera, gyro_rotations
from lbds.acquire.device import Device, Sample, create, host_now_ns
from lbds.acquire.rig import Rig
from lbds.acquire.sample_queue import QueueFullError, SampleQueue
from lbds.schemas import lbds_version, software_versions, topics
from lbds.schemas.errors import DeviceError, LbdsError, OutputError
from lbds.schemas.outputs import os_error, temporary_path
from lbds.schemas.recording.parts import existing_outputs
from lbds.schemas.recording.parts_writer import DEFAULT_MIN_FREE_BYTES, FreeSpaceGuard, PartsWriter
from lbds.schemas.recording.writer import RecordingSink, RecordingWriter

log = logging.getLogger(__name__)

#: A chunk is closed after this long even when not full, so a crash loses at most this much.
CHUNK_SECONDS = 0.25
#: After a device vanished or failed to open, the next attempt waits this long, doubling with
#: each failure up to ``REOPEN_MAX_S``: a replugged adapter is back within that of reappearing.
REOPEN_FIRST_S = 0.05
REOPEN_MAX_S = 0.5
READ_TIMEOUT_S = 0.1


@dataclass
class DeviceStatus:
    """One line of the live view and of ``/diagnostics``.

    ``recorder_dropped`` is every loss on the recorder's side: ``queue_dropped`` (samples the
    full queue refused), ``kernel_dropped`` (datagrams the kernel dropped because the socket
    was not drained in time) and ``driver_overruns`` (serial overruns); ``host_drops`` says
    where the last two come from for this device, or ``not exposed``.
    """

    name: str
    backend: str
    state: str
    samples: int
    rate_hz: float
    device_lost: int
    bad_checksums: int
    incomplete_frames: int
    garbage_bytes: int
    malformed: int
    recorder_dropped: int
    reopened: int
    last_error: str
    queue_dropped: int = 0
    kernel_dropped: int = 0
    driver_overruns: int = 0
    host_drops: str = "not exposed"

    def values(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("name", "backend", "state")}


class DeviceReader(threading.Thread):
    """Reads one device into the shared queue and reopens it when it vanishes."""

    def __init__(
        self,
        device: Device,
        sink: SampleQueue,
        stop: threading.Event,
        *,
        tap: Callable[[Sample], None] | None = None,
    ) -> None:
        super().__init__(name=f"lbds-reader-{device.name}", daemon=True)
        self.device = device
        self.sink = sink
        self.tap = tap  # also sees every sample (the adaptive exposure's gyro input)
        self.stop = stop
        self.state = "opening"
        self.per_topic: dict[str, int] = {}
        self.recorder_dropped = 0
        self.reopened = 0
        self.last_error = ""
        self.first_attempt = threading.Event()
        self.described: dict[str, Any] = {}

    def _open(self) -> bool:
        try:
            self.device.open()
        except (LbdsError, OSError) as err:
            said_before = self.last_error == str(err)
            self.state, self.last_error = "reopening", str(err)
            log.log(
                logging.DEBUG if said_before else logging.WARNING,
                "%s: cannot open: %s (retrying at least every %.1f s)",
                self.device.name,
                err,
                REOPEN_MAX_S,
            )
            return False
        except Exception as err:  # a backend bug must not end the recording
            self.state, self.last_error = "reopening", f"{type(err).__name__}: {err}"
            log.exception("%s: unexpected error while opening; retrying", self.device.name)
            return False
        finally:
            self.first_attempt.set()
        self.state = "recording"
        self.described = self.device.describe()
        return True

    def run(self) -> None:
        is_open = False
        wait_s = REOPEN_FIRST_S
        while not self.stop.is_set():
            if not is_open:
                is_open = self._open()
                if not is_open:
                    self.stop.wait(wait_s)
                    wait_s = min(2 * wait_s, REOPEN_MAX_S)
                    continue
                wait_s = REOPEN_FIRST_S
            try:
                batch = self.device.read(READ_TIMEOUT_S)
            except (LbdsError, OSError) as err:
                log.warning("%s vanished: %s; reopening", self.device.name, err)
                self.state, self.last_error = "reopening", str(err)
            except Exception as err:  # a backend bug must not end the recording
                log.exception("%s: unexpected error in its backend; reopening", self.device.name)
                self.state, self.last_error = "reopening", f"{type(err).__name__}: {err}"
            else:
                self._deliver(batch)
                continue
            self.reopened += 1
            self._close()
            is_open = False
            self.stop.wait(REOPEN_FIRST_S)

        try:  # what it received but had not handed over yet (a reading process's last batch)
            if is_open:
                self._deliver(self.device.drain())
        except (LbdsError, OSError) as err:
            log.warning("%s: error while closing: %s", self.device.name, err)
        try:  # closes it if open, and ends what outlives a close (its reading process)
            self.device.shutdown()
        except (LbdsError, OSError) as err:
            log.warning("%s: error while closing: %s", self.device.name, err)
        self.state = "closed"

    def _deliver(self, batch: list[Sample]) -> None:
        for sample in batch:
            if self.tap is not None:
                self.tap(sample)
            try:  # a sample from a device's own process comes encoded already
                encoded = sample.encoded()
            except DeviceError as err:  # a backend bug: the sample is counted, not written
                self.device.counters.malformed += 1
                log.warning("%s: %s", self.device.name, err)
                continue
            try:
                self.sink.put_nowait(encoded)
            except QueueFullError:
                self.recorder_dropped += 1
            self.per_topic[sample.topic.name] = self.per_topic.get(sample.topic.name, 0) + 1

    @property
    def samples(self) -> int:
        """Device samples so far: messages on its busiest topic (an image and its info are one)."""
        return max(self.per_topic.values(), default=0)

    def _close(self) -> None:
        try:
            self.device.close()
        except (LbdsError, OSError) as err:
            log.warning("%s: error while closing: %s", self.device.name, err)


class Recorder:
    """Records a rig into ``out``.

    A new ``out`` is written in place, so that after a crash (even SIGKILL) it holds every
    finished chunk for ``lbds recover``. An existing ``out`` is replaced only with ``overwrite``,
    and only when the new recording has data: until then it goes to a hidden temporary file
    beside ``out`` (which a crash leaves for ``lbds recover``), and the old file stays as it was.

    Args:
        rig: the devices to read (from :func:`lbds.acquire.rig.load_rig`).
        out: the ``.mcap`` file to write.
        duration_s: stop after this long (None: until :meth:`stop`).
        overwrite: replace an existing ``out`` (when the new recording has data).
        adaptive_exposure: keep the camera's predicted blur under this many pixels by setting
            its exposure from the gyro (None: the rig file's exposure throughout).
        split_duration_s, split_bytes: write ``out`` as numbered parts and a manifest
            (:class:`~lbds.schemas.recording.parts_writer.PartsWriter`), a new part every so many
            seconds of recording or bytes.
        min_free_bytes: end the recording cleanly (finalised, then :class:`OutputError`) when
            the disk has less free space than this (or twice a second's writing); 0: never.

    Raises:
        OutputError: ``out`` exists and ``overwrite`` is not given; the parts of a recording
            or manifest exist.
        ConfigError: ``adaptive_exposure`` on a rig without a settable camera, a gyro with its
            rotation into the camera, or the camera matrix.
    """

    def __init__(
        self,
        rig: Rig,
        out: Path,
        *,
        duration_s: float | None = None,
        overwrite: bool = False,
        adaptive_exposure: float | None = None,
        split_duration_s: float | None = None,
        split_bytes: int | None = None,
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
    ) -> None:
        backends.load_all()
        self.split = split_duration_s is not None or split_bytes is not None
        if self.split and (existing := existing_outputs(out)):
            raise OutputError(
                f"{out}: {existing[0]} exists; give a new name (a recording in parts is "
                "never replaced: remove the old parts and manifest first)",
                parameter="out",
            )
        if out.exists() and not overwrite and not self.split:
            raise OutputError(
                f"{out}: exists; give a new name, or overwrite it",
                parameter="out",
                remedy="overwrite",
            )
        if out.is_dir():
            raise OutputError(f"{out}: is a folder; give a file name (.mcap)", parameter="out")
        self.rig = rig
        self.out = out
        self.written = out  # the recording's handle: ``out``, or the manifest of its parts
        self.duration_s = duration_s
        self.split_duration_s = split_duration_s
        self.split_bytes = split_bytes
        self.guard = FreeSpaceGuard(out.parent, min_free_bytes=min_free_bytes)
        self.ended_early: str | None = None
        self.devices = {
            name: create(name, config, own_process=True) for name, config in rig.devices.items()
        }
        self.exposure: AdaptiveExposure | None = None
        if adaptive_exposure is not None:
            camera = controllable_camera(self.devices)
            self.exposure = AdaptiveExposure(
                camera,
                max_blur_px=adaptive_exposure,
                calibration=rig.calibration,
                rotations=gyro_rotations(rig.calibration, self.devices),
                describe=camera.describe,
            )
        self._stop = threading.Event()
        self._queue = SampleQueue()
        taps = self.exposure.gyro_devices(self.devices) if self.exposure is not None else set()
        for name in taps:  # the adaptive exposure reads their samples' messages
            setattr(self.devices[name], "keep_messages", True)  # noqa: B010 (only some have it)
        self.readers = [
            DeviceReader(
                d,
                self._queue,
                self._stop,
                tap=self.exposure.observe if self.exposure and d.name in taps else None,
            )
            for d in self.devices.values()
        ]
        self._last_counts: dict[str, tuple[int, float]] = {}
        self._started = time.monotonic()
        self.bytes_written = 0

    def stop(self) -> None:
        """Ask the recording to end; :meth:`run` finalises the file and returns."""
        self._stop.set()

    def status(self, *, since_start: bool = False) -> list[DeviceStatus]:
        """Every device's state and counters; its rate since the previous call (or the start)."""
        now = time.monotonic()
        out = []
        for reader in self.readers:
            if since_start:
                previous, since = 0, self._started
            else:
                previous, since = self._last_counts.get(reader.device.name, (0, self._started))
                self._last_counts[reader.device.name] = (reader.samples, now)
            rate = (reader.samples - previous) / (now - since) if now > since else 0.0
            c = reader.device.counters
            out.append(
                DeviceStatus(
                    name=reader.device.name,
                    backend=reader.device.backend,
                    state=reader.state,
                    samples=reader.samples,
                    rate_hz=round(rate, 2),
                    device_lost=c.device_lost,
                    bad_checksums=c.bad_checksums,
                    incomplete_frames=c.incomplete_frames,
                    garbage_bytes=c.garbage_bytes,
                    malformed=c.malformed,
                    recorder_dropped=reader.recorder_dropped + c.kernel_dropped + c.driver_overruns,
                    reopened=reader.reopened,
                    last_error=reader.last_error,
                    queue_dropped=reader.recorder_dropped,
                    kernel_dropped=c.kernel_dropped,
                    driver_overruns=c.driver_overruns,
                    host_drops=c.host_drops,
                )
            )
        return out

    def _controller(self) -> dict[str, Any]:
        """The adaptive exposure's settings, for the ``lbds.run`` record."""
        control = self.exposure
        assert control is not None
        return {
            "max_blur_px": control.max_blur_px,
            "headroom": control.headroom,
            "window_s": control.window_ns / 1e9,
            "camera": control.camera.name,
            "gyro_topics": sorted(control.rotations),
        }

    def _diagnostics(self, writer: RecordingSink, statuses: list[DeviceStatus]) -> None:
        now = host_now_ns()
        array = messages.diagnostic_array(
            host_ns=now,
            statuses=[
                messages.diagnostic_status(
                    name=f"lbds/{s.name}",
                    hardware_id=s.backend,
                    values=s.values(),
                    level=0 if s.state == "recording" and s.recorder_dropped == 0 else 1,
                    message=s.state if not s.last_error else f"{s.state}: {s.last_error}",
                )
                for s in statuses
            ],
        )
        writer.write(topics.DIAGNOSTICS, array, log_time_ns=now)

    def run(
        self, *, on_status: Callable[[list[DeviceStatus], int], None] | None = None
    ) -> list[DeviceStatus]:
        """Record until the duration is over or :meth:`stop` is called; returns final status.

        Raises:
            OutputError: the disk filled up (the file up to there is kept for ``lbds recover``),
                or no device delivered anything (nothing is kept; an existing ``out`` stays), or
                the free-space guard ended the recording (after finalising it).
        """
        writer: RecordingSink
        if self.split:
            seconds = self.split_duration_s
            writer = PartsWriter(
                self.out,
                split_duration_ns=None if seconds is None else round(seconds * 1e9),
                split_bytes=self.split_bytes,
                compression=self.rig.compression,
            )
            target = self.written = writer.path
        else:
            target = temporary_path(self.out) if self.out.exists() else self.out
            try:
                writer = RecordingWriter(target, compression=self.rig.compression)
            except LbdsError:
                if target != self.out:
                    target.unlink(missing_ok=True)
                raise
        try:
            final = self._record(writer, on_status)
        except OSError as err:  # the disk is full or vanished: keep what is on it
            self._stop.set()
            for reader in self.readers:
                reader.join(timeout=2.0)
            raise OutputError(
                f"{os_error(err, self.out)}; the recording so far is in {target}: "
                f"`lbds recover {target}` into a new file makes it whole"
            ) from err
        except BaseException:
            self._stop.set()
            raise
        finally:
            if self.exposure is not None:
                self.exposure.stop()
        if sum(s.samples for s in final) == 0:
            for path in writer.files() if isinstance(writer, PartsWriter) else [target]:
                path.unlink(missing_ok=True)
            replacing = not self.split and target != self.out
            kept = f"; {self.out} is left as it was" if replacing else ""
            raise OutputError(f"{self.out}: no device delivered any data, nothing recorded{kept}")
        if not self.split and target != self.out:
            os.replace(target, self.out)
        if self.ended_early is not None:
            raise OutputError(
                f"{self.written}: recording ended after {time.monotonic() - self._started:.1f} s: "
                f"{self.ended_early}; it is finalised; free some space or lower the guard's "
                "floor",
                remedy="min_free_bytes",
            )
        return final

    def _record(
        self,
        writer: RecordingSink,
        on_status: Callable[[list[DeviceStatus], int], None] | None,
    ) -> list[DeviceStatus]:
        started_ns = host_now_ns()
        with writer:
            writer.add_metadata(
                topics.META_RUN,
                {
                    "source": "recorded",
                    "rig": self.rig.name,
                    "rig_file": self.rig.source,
                    "host": socket.gethostname(),
                    "time_origin_ns": started_ns,
                    "lbds_version": lbds_version(),
                    "software": software_versions(),
                    "chunk_compression": str(self.rig.compression),
                    **({} if self.exposure is None else {"adaptive_exposure": self._controller()}),
                },
            )
            if self.rig.calibration:
                writer.add_metadata(topics.META_CALIBRATION, self.rig.calibration)
            # devices read in processes of their own first: their interpreters take a while to
            # start, and the streams should begin together (a camera that opened first would
            # have seconds of frames queued ahead of the gyros' first samples)
            own = [r for r in self.readers if r.device.own_process]
            for reader in own:
                reader.start()
            for reader in own:
                reader.first_attempt.wait(timeout=15.0)
            for reader in self.readers:
                if reader not in own:
                    reader.start()
            if self.exposure is not None:
                self.exposure.start()  # acts once the camera has opened and the gyro delivers
            for reader in self.readers:
                reader.first_attempt.wait(timeout=15.0)
            writer.add_metadata(
                topics.META_RIG,
                {
                    "devices": {
                        r.device.name: r.described
                        or {**self.rig.devices[r.device.name], "not_open_at_start": r.last_error}
                        for r in self.readers
                    }
                },
            )
            start = self._started = time.monotonic()
            # parts end by the samples' host time since here, taken after ``start``: a sample
            # past the duration is then past the stop too, so no part begins after the last
            start_host_ns = last_ns = host_now_ns()
            next_report = start + 1.0
            next_flush = start + CHUNK_SECONDS
            while True:
                sample = self._queue.get(0.05)
                if sample is not None:
                    assert sample.cdr is not None  # the readers queue samples encoded
                    writer.write_cdr(
                        sample.topic,
                        sample.cdr,
                        log_time_ns=sample.host_ns,
                        publish_time_ns=sample.device_ns,
                        sequence=sample.sequence,
                    )
                    last_ns = sample.host_ns
                now = time.monotonic()
                if now >= next_flush:
                    writer.flush()
                    next_flush = now + CHUNK_SECONDS
                if now >= next_report:
                    statuses = self.status()
                    self._diagnostics(writer, statuses)
                    next_report += 1.0
                    self.bytes_written = writer.bytes_written
                    low = self.guard.check(self.bytes_written)
                    if low is not None and not self._stop.is_set():
                        log.warning("%s: %s; ending the recording", self.written, low)
                        self.ended_early = low
                        self._stop.set()
                    if on_status:
                        on_status(statuses, self.bytes_written)
                if self.duration_s is not None and now - start >= self.duration_s:
                    self._stop.set()
                if isinstance(writer, PartsWriter) and not self._stop.is_set():
                    writer.rotate_if_due(elapsed_ns=last_ns - start_host_ns)
                readers_done = not any(r.is_alive() for r in self.readers)
                if self._stop.is_set() and readers_done and self._queue.empty():
                    break
            self._diagnostics(writer, self.status())
            final = self.status(since_start=True)
        return final
