"""Methods kept apart from the benchmark and from each other; their faults as one line.

* **Own inputs.** A method of yours (``--method``, an entry point: every method not built in)
  runs in a process of its own, one per method and worker, kept for the run (its start, about a
  second, is paid once): it gets a copy of each frame and its context and cannot reach the
  split, the other methods' inputs or the benchmark's state; it runs with the worker's OpenCV
  and FFT threads (one per worker of a local cluster). A built-in method runs in the worker, on
  copies of the arrays it is given (``bench/method_isolation.py`` times the difference).
* **Time limit.** Each frame of a method of yours has ``timeout_s`` (``--method-timeout``); a
  method still running then is stopped (its process killed) and named.
* **Faults.** An exception (``sys.exit`` too) is one line with the method's name, the frame and
  the ``file:line`` of the raise in the method's own file (else the innermost frame); the
  traceback rides along as the error's note, logged at INFO (``lbds -v``). A process that dies
  (a crash in native code, ``os._exit``) is named with its exit status.
* **Output.** :func:`checked_image`: the frame's shape, real floats, all finite, and an image on
  the scale ``[0, 1]`` (the median of :data:`MEDIAN_SAMPLE` evenly spaced pixels within
  ``[-MEDIAN_MARGIN, 1 + MEDIAN_MARGIN]``: a 0–255 image is refused, a deconvolution's ringing
  beyond ``[0, 1]`` is not); then clipped to ``[0, 1]`` as the package docstring says.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import fcntl
import logging
import os
import pickle
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import ConfigError, LbdsError
from lbds.tools.benchmark.registry import Method, MethodInput, available_methods, load_method
from lbds.tools.restoration import fft

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "MEDIAN_MARGIN",
    "MethodProcess",
    "call_method",
    "checked_image",
    "close_method_processes",
    "method_fault",
    "prepare_method",
]

log = logging.getLogger(__name__)

#: The default time limit of one frame of a method of yours, seconds (generous: a stuck method
#: is stopped, a slow one is not).
DEFAULT_TIMEOUT_S = 600.0
#: How far outside ``[0, 1]`` a restored frame's median may lie (module docstring).
MEDIAN_MARGIN = 0.25
#: About how many evenly spaced pixels that median is taken over.
MEDIAN_SAMPLE = 4096
#: How long a method's process may take to start and load the method, at least, seconds.
START_TIMEOUT_S = 120.0
_HEADER = 8  # bytes of a message's length


def where(sequence: str, index: int) -> str:
    """``frame 3 of Sp02-000``: the frame a message is about."""
    return f"frame {index} of {sequence}" if sequence else f"frame {index}"


def checked_image(
    name: str, restored: Any, *, shape: tuple[int, ...], at: str
) -> npt.NDArray[np.float32]:
    """A method's restored frame, checked (module docstring) and clipped to ``[0, 1]``.

    Args:
        name: the method's name, for the message.
        restored: what it returned.
        shape: the frame's shape, (H, W) or (H, W, 3).
        at: the frame, for the message (:func:`where`).

    Returns:
        ``shape`` float32 in ``[0, 1]``.

    Raises:
        ConfigError: naming the method, the frame and what is wrong.
    """
    try:
        image = np.asarray(restored)
    except Exception as err:  # an object numpy cannot read as an array
        raise ConfigError(
            f"method {name} returned a {type(restored).__name__} for {at}, not an image array"
        ) from err
    if image.shape != tuple(shape):
        raise ConfigError(
            f"method {name} returned a {image.shape} array for the {tuple(shape)} {at}; return "
            "the frame's shape"
        )
    if image.dtype.kind != "f":
        hint = " (for 0–255 values: divide by 255)" if image.dtype.kind in "uib" else ""
        raise ConfigError(
            f"method {name} returned {image.dtype} values for {at}; return real floats in "
            f"[0, 1]{hint}"
        )
    bad = image.size - int(np.count_nonzero(np.isfinite(image)))
    if bad:
        raise ConfigError(
            f"method {name} returned {bad} NaN or infinite values (of {image.size}) for {at}; "
            "return finite values in [0, 1]"
        )
    sample = image.reshape(-1)[:: max(1, image.size // MEDIAN_SAMPLE)]  # np.median of all: 50 ms
    median = float(np.median(sample)) if image.size else 0.0
    if not -MEDIAN_MARGIN <= median <= 1.0 + MEDIAN_MARGIN:
        raise ConfigError(
            f"method {name} returned an image of median {median:.4g} for {at}: not on the "
            "scale [0, 1] of its input (for 0–255 values: divide by 255)"
        )
    out: npt.NDArray[np.float32] = np.clip(image, 0.0, 1.0).astype(np.float32, copy=False)
    return out


def _fault(name: str, exc: BaseException, function: Any, at: str) -> tuple[str, str]:
    """The one line and the traceback of ``exc`` raised by method ``name``'s ``function``."""
    frames = traceback.extract_tb(exc.__traceback__)
    own = getattr(getattr(function, "__code__", None), "co_filename", None)
    mine = [f for f in frames if f.filename == own]
    place = (mine or frames)[-1] if frames else None
    located = f" at {place.filename}:{place.lineno}" if place is not None else ""
    if isinstance(exc, SystemExit):
        what = f"it called sys.exit({exc.code!r})"
    else:
        text = " ".join(str(exc).split())
        what = f"{type(exc).__name__}: {text[:300]}" if text else type(exc).__name__
    line = f"method {name} failed on {at}{located}: {what} (lbds -v bench shows the traceback)"
    return line, "".join(traceback.format_exception(exc))


def method_fault(name: str, exc: BaseException, function: Any, at: str) -> ConfigError:
    """The :class:`ConfigError` for ``exc`` raised by a method, its traceback as a note."""
    line, details = _fault(name, exc, function, at)
    error = ConfigError(line)
    error.add_note(details)
    return error


def prepare_method(method: Method, *, timeout_s: float) -> None:
    """Start ``method``'s process now if it runs in one (so no frame's time includes it)."""
    if method.origin != "built-in":
        _process(method, timeout_s).start()


def call_method(
    method: Method, frame: MethodInput, params: Mapping[str, Any], *, timeout_s: float
) -> Any:
    """``method`` on ``frame``: a built-in here on copies of its arrays, any other in its own
    process (:class:`MethodProcess`).

    Raises:
        ConfigError: the method failed, overran ``timeout_s`` or its process died.
    """
    if method.origin != "built-in":
        return _process(method, timeout_s).run(frame, params)
    copies = {k: np.array(v) for k, v in vars(frame).items() if isinstance(v, np.ndarray)}
    frame = MethodInput(**{**vars(frame), **copies})
    try:
        return method.function(frame, **params)
    except LbdsError:
        raise
    except Exception as exc:
        at = where(frame.sequence, frame.index)
        raise method_fault(method.name, exc, method.function, at) from exc


# --------------------------------------------------------------------------------------------
# a method in its own process
# --------------------------------------------------------------------------------------------

_PROCESSES: dict[tuple[int, str, str | None, float], MethodProcess] = {}
_PROCESSES_LOCK = threading.Lock()


def _process(method: Method, timeout_s: float) -> MethodProcess:
    """This thread's process of ``method`` (started on first use, kept for the run)."""
    key = (threading.get_ident(), method.name, method.spec, timeout_s)
    with _PROCESSES_LOCK:
        found = _PROCESSES.get(key)
        if found is None:
            found = _PROCESSES[key] = MethodProcess(method, timeout_s=timeout_s)
    return found


@atexit.register
def close_method_processes() -> None:
    """Stop every method process this process started."""
    with _PROCESSES_LOCK:
        processes = list(_PROCESSES.values())
        _PROCESSES.clear()
    for process in processes:
        process.close()


def _widen(fd: int) -> None:
    """Linux: a pipe of up to 1 MiB (the unprivileged limit), not 64 KiB: a frame then passes in
    a few turns of the two processes, not in a hundred (each a wait for a core when busy)."""
    with contextlib.suppress(AttributeError, OSError):
        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, 1 << 20)


def _send(stream: Any, message: Any) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(len(data).to_bytes(_HEADER, "little") + data)
    stream.flush()


def _read_exactly(fd: int, size: int, deadline: float) -> bytes:
    """``size`` bytes from ``fd`` by ``deadline`` (monotonic); TimeoutError, EOFError."""
    parts, got = [], 0
    while got < size:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not select.select([fd], [], [], remaining)[0]:
            raise TimeoutError
        chunk = os.read(fd, min(size - got, 1 << 22))
        if not chunk:
            raise EOFError
        parts.append(chunk)
        got += len(chunk)
    return b"".join(parts)


def _receive(fd: int, deadline: float) -> Any:
    size = int.from_bytes(_read_exactly(fd, _HEADER, deadline), "little")
    return pickle.loads(_read_exactly(fd, size, deadline))


class MethodProcess:
    """A method of yours in a process of its own (module docstring).

    Args:
        method: the method (loaded in the process again, by its spec or its entry point's name).
        timeout_s: the time limit of one frame, seconds.
    """

    def __init__(self, method: Method, *, timeout_s: float) -> None:
        self.method = method
        self.timeout_s = timeout_s
        self._child: subprocess.Popen[bytes] | None = None
        self._to: Any = None
        self._from = -1

    def start(self) -> None:
        """Start the process and load the method in it, unless it is running."""
        if self._child is not None and self._child.poll() is not None:
            self._stop()  # it ended between frames (its worker thread ended): start anew
        if self._child is not None:
            return
        child_reads, parent_writes = os.pipe()
        parent_reads, child_writes = os.pipe()
        for fd in (parent_writes, child_writes):
            _widen(fd)
        code = f"import lbds.tools.benchmark.isolation as i; i.serve({child_reads}, {child_writes})"
        self._child = subprocess.Popen(
            [sys.executable, "-c", code],
            pass_fds=(child_reads, child_writes),
            stdin=subprocess.DEVNULL,
            close_fds=True,
        )
        os.close(child_reads)
        os.close(child_writes)
        self._to = os.fdopen(parent_writes, "wb")
        self._from = parent_reads
        hello = {
            "sys_path": sys.path,
            "name": self.method.name,
            "spec": self.method.spec,
            "threads": (cv2.getNumThreads(), fft.threads()),  # the worker's (execute.py)
        }
        self._ask(hello, at="its start", timeout_s=max(self.timeout_s, START_TIMEOUT_S))

    def run(self, frame: MethodInput, params: Mapping[str, Any]) -> Any:
        """The method's result on ``frame`` (an array; :func:`checked_image` checks it).

        Raises:
            ConfigError: the method raised, overran the time limit, or its process died.
        """
        self.start()
        at = where(frame.sequence, frame.index)
        return self._ask((frame, dict(params)), at=at, timeout_s=self.timeout_s)

    def _ask(self, message: Any, *, at: str, timeout_s: float) -> Any:
        name = self.method.name
        try:
            _send(self._to, message)
            answer = _receive(self._from, time.monotonic() + timeout_s)
        except TimeoutError:
            self._stop()
            raise ConfigError(
                f"method {name} was stopped on {at}: still running after {timeout_s:g} s "
                "(--method-timeout S sets the limit per frame)"
            ) from None
        except (EOFError, BrokenPipeError) as err:
            status = self._stop()
            how = f"killed by signal {-status}" if status < 0 else f"exit status {status}"
            raise ConfigError(f"method {name} ended its process on {at} ({how})") from err
        kind, value, details = answer
        if kind == "failed":
            self._stop()
            error = ConfigError(value)
            if details:
                error.add_note(details)
            raise error
        return value

    def _stop(self) -> int:
        """Kill the process (if running); its exit status (negative: the signal)."""
        child, self._child = self._child, None
        if self._to is not None:
            with contextlib.suppress(OSError):
                self._to.close()
            self._to = None
        if self._from >= 0:
            os.close(self._from)
            self._from = -1
        if child is None:
            return 0
        if child.poll() is None:
            child.kill()
        return child.wait()

    def close(self) -> None:
        self._stop()


# --------------------------------------------------------------------------------------------
# the method's process
# --------------------------------------------------------------------------------------------


def _die_with_parent() -> None:
    """Linux: be killed when the parent dies (a stuck method outlives no benchmark)."""
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError, TypeError):
        return
    if os.getppid() != parent:
        os._exit(0)


def _load(name: str, spec: str | None) -> Method:
    if spec is not None:
        return load_method(spec)
    known = available_methods()
    if name not in known:
        raise ConfigError(f"method {name!r} is not registered in its process; install it there")
    return known[name]


def serve(read_fd: int, write_fd: int) -> None:
    """The method process's loop: load the method, then answer frames until end of input.

    Every answer is ``(kind, value, details)``: ``("ok", array, "")`` or
    ``("failed", one line, traceback)``.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the benchmark's to handle
    _die_with_parent()
    inbox, outbox = os.fdopen(read_fd, "rb"), os.fdopen(write_fd, "wb")

    def receive() -> Any:
        header = inbox.read(_HEADER)
        if len(header) < _HEADER:
            raise EOFError
        return pickle.loads(inbox.read(int.from_bytes(header, "little")))

    try:
        hello = receive()
        sys.path[:] = hello["sys_path"]
        cv2.setNumThreads(hello["threads"][0])
        fft.set_threads(hello["threads"][1])
        try:
            method = _load(hello["name"], hello["spec"])
        except BaseException as exc:  # loading it: any fault is the method's
            line, details = _fault(hello["name"], exc, None, "its loading")
            _send(outbox, ("failed", str(exc) if isinstance(exc, LbdsError) else line, details))
            return
        _send(outbox, ("ok", None, ""))
        while True:
            frame, params = receive()
            at = where(frame.sequence, frame.index)
            try:
                result = method.function(frame, **params)
            except BaseException as exc:  # sys.exit and all: the method's fault
                _send(outbox, ("failed", *_fault(method.name, exc, method.function, at)))
                continue
            try:
                value = np.asarray(result)
            except Exception:  # a ragged list, an object numpy cannot read
                value = np.empty((), dtype=object)
            if value.dtype == object:
                line = f"method {method.name} returned a {type(result).__name__} for {at}"
                _send(outbox, ("failed", f"{line}, not an image array", ""))
                continue
            _send(outbox, ("ok", value, ""))
    except (EOFError, BrokenPipeError):
        return
