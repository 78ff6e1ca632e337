"""Executing a benchmark run: the plan, the cache, Dask or synchronous execution, the report.

:func:`run_bench` is ``lbds bench``; the scheduler choices are the package docstring's.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from lbds.schemas import lbds_version
from lbds.schemas.errors import ConfigError, LbdsError
from lbds.schemas.outputs import create_folder
from lbds.tools import restoration
from lbds.tools.benchmark.cache import load_cached, store
from lbds.tools.benchmark.isolation import DEFAULT_TIMEOUT_S, close_method_processes
from lbds.tools.benchmark.methods import check_detectors, method_params, resolve_methods
from lbds.tools.benchmark.plan import Unit, plan_units
from lbds.tools.benchmark.units import group_units, run_units
from lbds.tools.metrics.fdaroc import LOCALISATION_FLOOR_PX, detector_thresholds

__all__ = ["SYNCHRONOUS", "BenchRun", "Progress", "run_bench"]

log = logging.getLogger(__name__)

#: The ``scheduler`` that runs every unit in this process, one after the other.
SYNCHRONOUS = "synchronous"

Progress = Callable[[int, int], None]


def _worker_setup(threads: int = 1) -> None:
    """``threads`` per worker (one process per core: 1) for OpenCV and the FFTs of
    :mod:`lbds.tools.restoration`, and glibc's malloc keeping freed frames for reuse."""
    cv2.setNumThreads(threads)
    restoration.set_fft_threads(threads)
    keep_freed_memory()


#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory() -> bool:
    """Let glibc reuse freed frame-sized arrays instead of mapping them afresh.

    Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which also turns off
    glibc's adaptive mmap threshold: every frame-sized temporary of the methods and detectors
    is then mapped, zeroed page by page and unmapped again, and a unit ran 1.7x slower than in
    one process. Arrays up to 256 MiB come from the heap, and it is trimmed only beyond 512 MiB
    free. Without glibc (no ``mallopt``) nothing changes.

    Returns:
        Whether malloc took the settings.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        ok = libc.mallopt(_M_MMAP_THRESHOLD, 256 << 20) and libc.mallopt(
            _M_TRIM_THRESHOLD, 512 << 20
        )
    except (OSError, AttributeError, TypeError):
        ok = False
    if not ok:
        log.debug("mallopt is not available; malloc keeps its own settings")
    return bool(ok)


def _run_group(group: Sequence[Unit], method_timeout_s: float) -> list[dict[str, Any]]:
    """:func:`run_units`, an :class:`LbdsError` returned as ``{"failure": error}`` (raised by
    the client; raised in a Dask worker, it would also be logged there, traceback and all)."""
    try:
        return run_units(group, method_timeout_s=method_timeout_s)
    except LbdsError as err:
        return [{"key": group[0].key, "failure": err}]


def _execute(
    todo: Sequence[Unit],
    *,
    scheduler: str | None,
    workers: int | None,
    threads: int | None,
    method_timeout_s: float,
    on_result: Callable[[dict[str, Any]], None],
) -> dict[str, Any]:
    """Run the units; returns the scheduler's description for the run info."""
    if not todo:
        return {"scheduler": scheduler or "local", "workers": 0}
    groups = group_units(todo)
    if scheduler == SYNCHRONOUS:
        if threads is not None:
            _worker_setup(threads)
        try:
            for group in groups:
                for result in _run_group(group, method_timeout_s):
                    on_result(result)
        finally:
            close_method_processes()
        return {"scheduler": SYNCHRONOUS, "workers": 1}
    from dask.distributed import Client, LocalCluster, as_completed

    if not log.isEnabledFor(logging.INFO):  # Dask logs every worker's start at INFO
        logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster: LocalCluster | None = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
        described = {"scheduler": "local", "workers": n}
    else:
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as err:
            raise ConfigError(
                f"--scheduler {scheduler}: cannot connect ({err}); start `dask scheduler` and "
                f"workers there, or leave --scheduler out for a local cluster"
            ) from err
        described = {"scheduler": scheduler, "workers": len(client.scheduler_info()["workers"])}
    try:
        client.run(_worker_setup, threads or 1)
        futures = [
            client.submit(_run_group, g, method_timeout_s, key=f"lbds-units-{g[0].key}", pure=False)
            for g in groups
        ]
        for future in as_completed(futures):
            for result in future.result():
                on_result(result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return described


@dataclass
class BenchRun:
    """What :func:`run_bench` did.

    Attributes:
        results: the ``results.json`` document.
        units: work units in all.
        computed: units computed (the rest came from the cache).
        seconds: wall time of the run.
        files: the report files written.
        rejected: cache entries found but not used (damaged or changed; computed again).
    """

    results: dict[str, Any]
    units: int
    computed: int
    seconds: float
    files: list[Path] = field(default_factory=list)
    rejected: int = 0


def run_bench(
    splits: Sequence[str | os.PathLike[str]],
    *,
    methods: Sequence[str],
    detectors: Sequence[str],
    out: str | os.PathLike[str],
    method_specs: Sequence[str] = (),
    params: Mapping[str, Mapping[str, Any]] | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    frames: int | None = None,
    batch: int = 4,
    n_thresholds: int = 100,
    thresholds: str = "fixed",
    cap_radius: bool = True,
    protocol: str = "lbds",
    threads: int | None = None,
    method_timeout_s: float = DEFAULT_TIMEOUT_S,
    progress: Progress | None = None,
) -> BenchRun:
    """Run the benchmark and write the report (:mod:`lbds.tools.report`) into ``out``.

    Args:
        splits: split files (``.h5``).
        methods: names of registered methods (built-in or entry points,
            :mod:`lbds.tools.benchmark.registry`); may be empty with ``method_specs``.
        detectors: names of :data:`lbds.tools.metrics.DETECTORS`.
        out: the report folder (created; ``out/.cache`` holds the unit results).
        method_specs: more methods, ``module:function`` or ``path/to/file.py:function``.
        params: per method, parameters overriding :data:`lbds.tools.benchmark.DEFAULT_PARAMS`.
        scheduler: None (local cluster), ``"tcp://…"`` or ``"synchronous"``.
        workers: local cluster size; default the number of cores.
        frames: at most this many frames per sequence, evenly spaced; None = all.
        batch: frames per work unit.
        n_thresholds: thresholds per detector.
        thresholds: ``"fixed"`` (shared by every method, frame and split; the default) or
            ``"sweep"`` (per frame and method), see the package docstring.
        cap_radius: cap the matching radius at half the ground-truth corner spacing (package
            docstring); False = the blur alone sets it.
        protocol: ``"lbds"`` (one-to-one matching, the default) or ``"thesis"`` (§3.4.1's
            counting), :mod:`lbds.tools.metrics.fdaroc`.
        threads: OpenCV and FFT threads per worker; None: 1 per worker of a cluster, and in
            ``"synchronous"`` the FFTs' own setting (``LBDS_THREADS``, else all cores).
        method_timeout_s: the time limit of one frame of a method of yours, seconds
            (:mod:`~lbds.tools.benchmark.isolation`).
        progress: called as ``progress(done, total)`` as units finish (cached ones first).

    Raises:
        ConfigError: a bad option, or a method failed, overran its time limit or returned no
            image in [0, 1] (one line naming it; its traceback, if any, as the error's note).
        SplitError: a missing or broken split or partner.
    """
    from lbds.tools import report

    start = time.perf_counter()
    if not splits:
        raise ConfigError("no split given; name one or more split files (.h5)")
    chosen_methods = resolve_methods(methods, method_specs)
    chosen_detectors = check_detectors(detectors)
    all_params = method_params(chosen_methods, params)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: need at least 1")
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads {threads}: need at least 1")
    if not (math.isfinite(method_timeout_s) and method_timeout_s > 0):
        raise ConfigError(f"--method-timeout {method_timeout_s}: give seconds above 0")
    units, info = plan_units(
        [Path(p) for p in splits],
        methods=chosen_methods,
        detectors=chosen_detectors,
        params=all_params,
        frames=frames,
        batch=batch,
        n_thresholds=n_thresholds,
        thresholds=thresholds,
        cap_radius=cap_radius,
        protocol=protocol,
    )
    out_dir = Path(out)
    cache = create_folder(out_dir / ".cache")
    results: dict[str, dict[str, Any]] = {}
    todo: list[Unit] = []
    rejected: list[str] = []
    for unit in units:
        cached, problem = load_cached(cache, unit)
        if cached is None:
            todo.append(unit)
            if problem is not None:
                rejected.append(problem)
        else:
            results[unit.key] = cached
    if rejected:
        log.warning(
            "bench: %d cache entr%s did not check and %s computed again (first: %s)",
            len(rejected), "y" if len(rejected) == 1 else "ies",
            "is" if len(rejected) == 1 else "are", rejected[0],
        )  # fmt: skip
    total = len(units)
    if progress is not None:
        progress(len(results), total)

    def on_result(result: dict[str, Any]) -> None:
        failure = result.get("failure")
        if isinstance(failure, LbdsError):
            raise failure
        store(cache, result)
        results[result["key"]] = result
        if progress is not None:
            progress(len(results), total)

    log.info("bench: %d units, %d cached, %d to compute", total, total - len(todo), len(todo))
    described = _execute(
        todo,
        scheduler=scheduler,
        workers=workers,
        threads=threads,
        method_timeout_s=method_timeout_s,
        on_result=on_result,
    )
    seconds = time.perf_counter() - start
    run_info = {
        "lbds_version": lbds_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "splits": [str(p) for p in splits],
        "methods": list(chosen_methods),
        "method_labels": {n: m.label or n for n, m in chosen_methods.items()},
        "method_info": {
            n: {**m.describe(), "params": all_params[n], "spec": m.spec}
            for n, m in chosen_methods.items()
        },
        "params": all_params,
        "detectors": list(chosen_detectors),
        "n_thresholds": n_thresholds,
        "threshold_mode": thresholds,
        "protocol": protocol,
        "matching_radius": (
            "max(floor, min(blur_px / 2, corner_spacing / 2))"
            if cap_radius and protocol == "lbds"
            else "max(floor, blur_px / 2)"
        ),
        "radius_floor_px": {d: LOCALISATION_FLOOR_PX[d] for d in chosen_detectors},
        "thresholds": (
            {
                d: [t if math.isfinite(t) else None for t in detector_thresholds(d, n_thresholds)]
                for d in chosen_detectors
            }
            if thresholds == "fixed"
            else None
        ),
        "frames_per_sequence": frames,
        "batch": batch,
        "units": total,
        "units_computed": len(todo),
        "units_cached": total - len(todo),
        "units_cache_rejected": len(rejected),
        "seconds": round(seconds, 3),
        **described,
    }
    document = report.build_results([results[u.key] for u in units], info, run_info)
    files = report.write_report(document, [results[u.key] for u in units], out_dir)
    seconds = time.perf_counter() - start
    return BenchRun(document, total, len(todo), seconds, files, rejected=len(rejected))
