"""The viewer's web server: one page, a small JSON/image API, on 127.0.0.1.

Routes (every ``seq`` is a sequence name, empty for a recording's one):

* ``/`` the page; ``/static/…`` its script, styles and the vendored uPlot.
* ``/api/info`` the file: kind, sequences, notes.
* ``/api/sequence?seq=`` exposure windows, plot layout, per-frame blur, thumbnails.
* ``/api/series?seq=&t0=&t1=&width=`` the plotted series in ``[t0, t1]``, min/max-downsampled.
* ``/api/exposure?seq=&i=`` the motion around frame i's exposure (raw samples).
* ``/api/frame?seq=&i=&which=blurred|sharp&width=&format=png|jpeg`` a frame, decoded now.
* ``/api/psf?seq=&i=`` its PSF grid as a PNG; ``/api/psf_info`` the grid's facts.
* ``/api/corners?seq=&i=&method=harris|fast&which=`` detected (and ground-truth) corners.

Errors answer JSON ``{"error": "one line"}`` with 400/404 (422 for a frame without pixels; 500
for a bug, logged in one line, the traceback at debug level), never a trace. Only requests whose
``Host`` is ``127.0.0.1:PORT`` or ``localhost:PORT`` are answered (421 otherwise, one log line): a
page of another site that a DNS rebinding points at 127.0.0.1 cannot read the file.
"""

import functools
import json
import logging
import math
import socket
import threading
import time
import webbrowser
from collections import OrderedDict
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from lbds.schemas.errors import LbdsError, RecordingError
from lbds.tools.viewer.imaging import DETECTORS, detect_corners, encode, psf_picture, resized
from lbds.tools.viewer.model import SequenceData, Source, ViewerError
from lbds.tools.viewer.series import MAX_POINTS, evenly_spaced, join, minmax_downsample

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
THUMBNAILS = 12
EXPOSURE_MARGIN = 0.5  # of the exposure length, on each side, in the small plots
MAX_EXPOSURE_POINTS = 2000
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def static_dir() -> Path:
    """The folder of the page's files (inside the installed package)."""
    return Path(str(resources.files("lbds.tools.viewer") / "static"))


def open_source(path: str | Path, *, sync_path: str | Path | None = None) -> Source:
    """The recording or split at ``path``, indexed and ready to serve.

    Raises:
        LbdsError: missing, unreadable, or neither an MCAP recording nor an lbds split.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(
            f"{p}: no such file; give a recording (.mcap) or a split (.h5)"
            if not p.exists()
            else f"{p}: not a file; give a recording (.mcap) or a split (.h5)"
        )
    try:
        with p.open("rb") as f:
            head = f.read(8)
    except OSError as err:
        raise RecordingError(f"{p}: cannot open ({err.strerror})") from err
    if head == HDF5_MAGIC or (p.suffix.lower() in (".h5", ".hdf5") and head != MCAP_MAGIC):
        from lbds.tools.viewer.split_source import SplitSource

        if sync_path is not None:
            raise ViewerError(f"{p}: --sync is for recordings; a split carries its sync")
        return SplitSource(p)
    if head == MCAP_MAGIC or p.suffix.lower() == ".mcap" or p.name.endswith(".parts.json"):
        from lbds.tools.viewer.recording_source import RecordingSource

        return RecordingSource(p, sync_path=sync_path)
    raise RecordingError(
        f"{p}: neither an MCAP recording nor an HDF5 split (unknown magic bytes); "
        f"give a .mcap (or .parts.json) from `lbds record`/`lbds simulate` or a .h5 from "
        "`lbds export`"
    )


def _floats(values: np.ndarray[Any, Any]) -> list[Any]:
    """A float array as JSON lists, NaN → None."""
    out: list[Any] = np.where(np.isfinite(values), values, np.nan).tolist()
    if np.isnan(values).any():
        return _nan_to_none(out)
    return out


def _nan_to_none(values: Any) -> Any:
    if isinstance(values, list):
        return [_nan_to_none(v) for v in values]
    return None if isinstance(values, float) and values != values else values


def jsonable(value: Any) -> Any:
    """``value`` as strict JSON takes it: NaN and ±inf → None (JSON has no NaN), numpy scalars
    and arrays → Python numbers and lists, tuples → lists, at any depth (a split's attributes
    hold NaN where a figure is not known)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class StrictJSONResponse(JSONResponse):
    """A JSON response that never holds NaN or infinity (:func:`jsonable`): a browser's
    ``JSON.parse`` refuses them, and Starlette's own refuses to write them (HTTP 500)."""

    def render(self, content: Any) -> bytes:
        return json.dumps(
            jsonable(content), ensure_ascii=False, allow_nan=False, separators=(",", ":")
        ).encode("utf-8")


class Viewer:
    """The API over one :class:`Source` (the methods behind the routes, testable without HTTP)."""

    def __init__(self, source: Source) -> None:
        self.source = source
        self._encoded: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self._lock = threading.Lock()

    def info(self) -> dict[str, Any]:
        return {
            "kind": self.source.kind,
            "file": self.source.path.name,
            "path": str(self.source.path),
            "notes": self.source.notes,
            "attrs": self.source.attrs(),
            "detectors": list(DETECTORS),
            "sequences": [
                {"name": name, **self._sequence_summary(name)}
                for name in self.source.sequence_names()
            ],
        }

    def _sequence_summary(self, name: str) -> dict[str, Any]:
        try:
            data = self.source.sequence(name)
        except LbdsError as err:
            return {"error": str(err)}
        return {"frames": data.frames, "attrs": data.attrs}

    def sequence(self, name: str) -> dict[str, Any]:
        data = self.source.sequence(name)
        t0, t1 = data.t_range()
        return {
            "name": data.name,
            "frames": data.frames,
            "exposure": _floats(data.exposure),
            "exposure_source": data.exposure_source,
            "t_range": [t0, t1],
            "image_size": list(data.image_size),
            "attrs": data.attrs,
            "charts": [self._chart_layout(c) for c in data.charts],
            "exposure_charts": [self._chart_layout(c) for c in data.exposure_charts],
            "blur": {k: _floats(v) for k, v in data.blur.items()},
            "has_sharp": data.has_sharp,
            "has_truth_corners": data.has_truth_corners,
            "thumbnails": evenly_spaced(data.frames, THUMBNAILS),
        }

    @staticmethod
    def _chart_layout(chart: Any) -> dict[str, Any]:
        return {
            "id": chart.id,
            "title": chart.title,
            "unit": chart.unit,
            "series": [
                {"label": label, "stream": entry.stream, "axis": k}
                for entry in chart.entries
                for k, label in enumerate(entry.labels)
            ],
        }

    def _chart_data(
        self, data: SequenceData, charts: list[Any], t0: float, t1: float, buckets: int | None
    ) -> list[dict[str, Any]]:
        out = []
        for chart in charts:
            times, columns = [], []
            for entry in chart.entries:
                stream = data.streams[entry.stream]
                values = stream.columns[entry.column] * chart.scale
                if buckets is None:
                    window = stream.window(t0, t1)
                    t = window.t
                    cols = [window.columns[entry.column] * chart.scale]
                    if t.size > MAX_EXPOSURE_POINTS:
                        step = -(-t.size // MAX_EXPOSURE_POINTS)
                        t, cols = t[::step], [cols[0][::step]]
                else:
                    t, cols = minmax_downsample(stream.t, [values], t0, t1, buckets)
                times.append(t)
                columns.append([cols[0][:, k] for k in range(cols[0].shape[1])])
            x, joined = join(times, columns)
            series = [col for stream_cols in joined for col in stream_cols]
            out.append({"id": chart.id, "data": [x.tolist(), *series]})
        return out

    def series(self, name: str, t0: float, t1: float, width: int) -> dict[str, Any]:
        data = self.source.sequence(name)
        if not (np.isfinite(t0) and np.isfinite(t1)) or t1 <= t0:
            raise ViewerError(f"bad time range [{t0}, {t1}]: need t0 < t1, seconds")
        streams = max(1, max((len(c.entries) for c in data.charts), default=1))
        buckets = max(16, min(int(width), MAX_POINTS // (2 * streams)))
        return {"t0": t0, "t1": t1, "charts": self._chart_data(data, data.charts, t0, t1, buckets)}

    def exposure(self, name: str, index: int) -> dict[str, Any]:
        data = self.source.sequence(name)
        data.check_index(index)
        start, end = (float(v) for v in data.exposure[index])
        margin = max(EXPOSURE_MARGIN * (end - start), 0.005)
        charts = self._chart_data(
            data, data.exposure_charts, start - margin, end + margin, buckets=None
        )
        blur = {k: _floats(np.asarray([v[index]]))[0] for k, v in data.blur.items()}
        return {"index": index, "start": start, "end": end, "charts": charts, "blur": blur}

    def frame(self, name: str, index: int, which: str, width: int | None, fmt: str) -> bytes:
        if which not in ("blurred", "sharp"):
            raise ViewerError(f"which={which!r}: use blurred or sharp")
        if fmt not in ("png", "jpeg"):
            raise ViewerError(f"format={fmt!r}: use png or jpeg")
        key = ("frame", name, index, which, width, fmt)
        with self._lock:
            if key in self._encoded:
                self._encoded.move_to_end(key)
                return self._encoded[key]
        image = self._pixels(name, index, which)
        body = encode(resized(image, width), fmt)
        with self._lock:
            self._encoded[key] = body
            while len(self._encoded) > 256:
                self._encoded.popitem(last=False)
        return body

    def _pixels(self, name: str, index: int, which: str) -> np.ndarray[Any, Any]:
        """The frame's image; :class:`ViewerError` (422) when it has no pixels (0 × 0)."""
        image = self.source.image(name, index, which)
        if image.size == 0:
            raise ViewerError(
                f"{self.source.path.name}: frame {index} is {image.shape[1]}×{image.shape[0]} "
                "pixels; there is nothing to show",
                status=422,
            )
        return image

    def psf_info(self, name: str, index: int) -> dict[str, Any] | None:
        psf = self.source.psf(name, index)
        if psf is None:
            return None
        return {
            "grid": list(psf.kernels.shape[:2]),
            "kernel": list(psf.kernels.shape[2:]),
            "source": psf.source,
            "blur_px": psf.blur_px,
        }

    def psf_png(self, name: str, index: int) -> bytes:
        psf = self.source.psf(name, index)
        if psf is None:
            raise ViewerError(
                f"{self.source.path.name}: no PSF for frame {index} "
                f"(a split has one; a recording needs its .sync.json and calibration)"
            )
        return encode(psf_picture(psf.kernels), "png")

    def corners(self, name: str, index: int, method: str, which: str) -> dict[str, Any]:
        if method not in DETECTORS:
            raise ViewerError(f"method={method!r}: use one of {', '.join(DETECTORS)}")
        start = time.perf_counter()
        image = self._pixels(name, index, which)
        found = detect_corners(image, method)
        truth = self.source.truth_corners(name, index)
        return {
            "index": index,
            "method": method,
            "which": which,
            "detected": np.round(found, 2).tolist(),
            "truth": None if truth is None else np.round(truth, 2).tolist(),
            "ms": round((time.perf_counter() - start) * 1e3, 1),
        }


#: The widest picture or plot the page may ask for, pixels.
MAX_WIDTH = 16384


def _int(request: Request, key: str, default: int | None = None) -> int:
    raw = request.query_params.get(key)
    if raw is None or raw == "":
        if default is None:
            raise ViewerError(f"missing query parameter {key}")
        return default
    try:
        return int(raw)
    except ValueError as err:
        raise ViewerError(f"{key}={raw!r} is not an integer") from err


def _width(request: Request, default: int | None) -> int | None:
    """The ``width`` parameter: pixels from 1 to :data:`MAX_WIDTH`, or ``default`` when absent."""
    if not request.query_params.get("width"):
        return default
    width = _int(request, "width")
    if not 1 <= width <= MAX_WIDTH:
        raise ViewerError(f"width={width} is outside 1 … {MAX_WIDTH} pixels")
    return width


def _float(request: Request, key: str) -> float:
    raw = request.query_params.get(key, "")
    try:
        return float(raw)
    except ValueError as err:
        raise ViewerError(f"{key}={raw!r} is not a number") from err


class LocalHostOnly:
    """ASGI middleware: answers only requests whose ``Host`` is ``127.0.0.1:port`` or
    ``localhost:port`` (the port may be left out for 80); 421 and one log line otherwise."""

    def __init__(self, app: ASGIApp, *, port: int) -> None:
        self.app = app
        self.port = port
        names = ("127.0.0.1", "localhost")
        self.allowed = {f"{n}:{port}" for n in names} | (set(names) if port == 80 else set())

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            host = dict(scope["headers"]).get(b"host", b"").decode("latin-1").lower()
            if host not in self.allowed:
                log.warning(
                    "viewer: refused %s for Host %r (serves 127.0.0.1:%d and localhost:%d only)",
                    scope.get("path", ""), host[:100], self.port, self.port,
                )  # fmt: skip
                response = JSONResponse(
                    {"error": f"Host {host[:100]!r} is not served; open http://127.0.0.1:"
                              f"{self.port}/"},
                    status_code=421,
                )  # fmt: skip
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _answered(endpoint: Callable[[Request], Response]) -> Callable[[Request], Response]:
    """``endpoint`` with an unexpected exception answered as JSON 500 and logged in one line
    (the traceback at debug level): a burst of failing requests cannot flood the log."""

    @functools.wraps(endpoint)
    def run(request: Request) -> Response:
        try:
            return endpoint(request)
        except LbdsError:
            raise
        except Exception as exc:
            log.error("viewer: %s failed: %s: %s", request.url.path, type(exc).__name__, exc)
            log.debug("viewer: %s failed", request.url.path, exc_info=exc)
            return JSONResponse(
                {"error": f"internal error in {request.url.path}: {type(exc).__name__}: {exc}"},
                status_code=500,
            )

    return run


def build_app(source: Source, *, port: int) -> Starlette:
    """The ASGI application serving ``source`` on 127.0.0.1:``port`` (:class:`LocalHostOnly`)."""
    viewer = Viewer(source)
    static = static_dir()

    def seq(request: Request) -> str:
        return request.query_params.get("seq", "")

    def image_response(body: bytes, fmt: str) -> Response:
        return Response(body, media_type=f"image/{fmt}", headers={"Cache-Control": "max-age=3600"})

    def index(request: Request) -> Response:
        return FileResponse(static / "index.html", headers={"Cache-Control": "no-cache"})

    def info(request: Request) -> Response:
        return StrictJSONResponse(viewer.info())

    def sequence(request: Request) -> Response:
        return StrictJSONResponse(viewer.sequence(seq(request)))

    def series(request: Request) -> Response:
        width = _width(request, None) or 1000
        return StrictJSONResponse(
            viewer.series(seq(request), _float(request, "t0"), _float(request, "t1"), width)
        )

    def exposure(request: Request) -> Response:
        return StrictJSONResponse(viewer.exposure(seq(request), _int(request, "i")))

    def frame(request: Request) -> Response:
        fmt = request.query_params.get("format", "png")
        width = _width(request, None)
        which = request.query_params.get("which", "blurred")
        return image_response(
            viewer.frame(seq(request), _int(request, "i"), which, width, fmt), fmt
        )

    def psf(request: Request) -> Response:
        return image_response(viewer.psf_png(seq(request), _int(request, "i")), "png")

    def psf_info(request: Request) -> Response:
        return StrictJSONResponse({"psf": viewer.psf_info(seq(request), _int(request, "i"))})

    def corners(request: Request) -> Response:
        method = request.query_params.get("method", "harris")
        which = request.query_params.get("which", "blurred")
        return StrictJSONResponse(viewer.corners(seq(request), _int(request, "i"), method, which))

    async def lbds_error(request: Request, exc: Exception) -> Response:
        status = getattr(exc, "status", None)
        if status is None:
            status = 404 if "out of range" in str(exc) or "no sequence" in str(exc) else 400
        return JSONResponse({"error": str(exc)}, status_code=status)

    endpoints = {
        "/": index,
        "/api/info": info,
        "/api/sequence": sequence,
        "/api/series": series,
        "/api/exposure": exposure,
        "/api/frame": frame,
        "/api/psf": psf,
        "/api/psf_info": psf_info,
        "/api/corners": corners,
    }
    routes: list[Route | Mount] = [Route(path, _answered(f)) for path, f in endpoints.items()]
    routes.append(Mount("/static", app=StaticFiles(directory=static), name="static"))
    app = Starlette(routes=routes, exception_handlers={LbdsError: lbds_error})
    app.add_middleware(LocalHostOnly, port=port)
    return app


def _bind(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((HOST, port))
    except OSError as err:
        sock.close()
        raise ViewerError(
            f"{HOST}:{port}: cannot listen ({err.strerror}); choose another --port or 0 for any"
        ) from err
    sock.listen(64)
    sock.setblocking(False)
    return sock


def _server(source: Source, port: int) -> uvicorn.Server:
    config = uvicorn.Config(
        build_app(source, port=port), log_level="warning", access_log=False, lifespan="off"
    )
    return uvicorn.Server(config)


class BackgroundViewer:
    """The viewer served from a thread (tests, notebooks); a context manager.

    Args:
        path: a recording or split.
        port: 0 for any free port.
        sync_path: a recording's sync result (None: ``RUN.sync.json`` beside it, if any).

    Raises:
        LbdsError: the file cannot be shown (before anything is served).
    """

    def __init__(
        self, path: str | Path, *, port: int = 0, sync_path: str | Path | None = None
    ) -> None:
        self.source = open_source(path, sync_path=sync_path)
        self._sock = _bind(port)
        self.port = int(self._sock.getsockname()[1])
        self.url = f"http://{HOST}:{self.port}/"
        self._server = _server(self.source, self.port)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._sock]}, daemon=True
        )

    def start(self) -> "BackgroundViewer":
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise ViewerError(f"{self.url}: the viewer did not start")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=10.0)
        self._sock.close()
        self.source.close()

    def __enter__(self) -> "BackgroundViewer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(
    path: str | Path,
    *,
    port: int = 0,
    open_browser: bool = True,
    sync_path: str | Path | None = None,
    announce: Callable[[str], None] | None = None,
) -> None:
    """Serve the viewer of a recording or split on 127.0.0.1 until Ctrl-C.

    The file is opened and indexed first, so a missing or broken file raises before anything
    listens.

    Args:
        path: a recording (``.mcap``, with ``RUN.sync.json`` beside it if present) or a split.
        port: the port; 0 picks a free one.
        open_browser: open the page in the default browser once listening.
        sync_path: a recording's sync result elsewhere than beside it.
        announce: called with one line naming the address (the CLI prints it).

    Raises:
        LbdsError: the file cannot be shown, or the port is taken.
    """
    source = open_source(path, sync_path=sync_path)
    try:
        sock = _bind(port)
    except LbdsError:
        source.close()
        raise
    bound = int(sock.getsockname()[1])
    url = f"http://{HOST}:{bound}/"
    line = f"lbds view: {source.path.name} at {url} (Ctrl-C stops)"
    log.info(line)
    if announce is not None:
        announce(line)
    if open_browser:
        threading.Timer(0.3, webbrowser.open, args=(url,)).start()
    try:
        _server(source, bound).run(sockets=[sock])
    finally:
        sock.close()
        source.close()
