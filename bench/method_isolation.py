"""What a method's own process costs per frame (issue 23 item 2): a method of yours runs in a
process of its own (:mod:`lbds.tools.benchmark.isolation`), its frame sent there and its result
back. Timed on ``--size`` W×H frames, in this process against its own process, for the frame
returned as it is (the transfer alone) and for Wiener with a 15 px PSF (a real method), each the
median of ``--repeats`` frames after one to warm up; the process's start is timed once::

    python bench/method_isolation.py --size 1280x960 --repeats 20
"""

import argparse
import dataclasses
import functools
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lbds.dataset.psf import linear_psf
from lbds.tools.benchmark.isolation import MethodProcess, call_method
from lbds.tools.benchmark.registry import MethodInput, load_method

METHODS = """
from lbds.tools import restoration
from lbds.tools.benchmark import method

@method(track="blind")
def same(frame):
    return frame.image

@method(track="non-blind")
def wiener(frame):
    return restoration.wiener(frame.image, frame.psf[0, 0], nsr=0.01)
"""


def median_seconds(run: Callable[[MethodInput], object], frame: MethodInput, repeats: int) -> float:
    run(frame)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run(frame)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1280x960")
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    rng = np.random.default_rng(0)
    psf = linear_psf(15.0, 0.3)[None, None].astype(np.float32)
    frame = MethodInput(
        rng.random((height, width), dtype=np.float32), sequence="bench", index=0,
        psf=psf, psf_centers=np.array([[[width / 2, height / 2]]]),
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "methods.py"
        path.write_text(METHODS)
        print(f"{width}×{height} float32 frames, median of {args.repeats}")
        for name in ("same", "wiener"):
            method = load_method(f"{path}:{name}")
            in_here = dataclasses.replace(method, origin="built-in")  # called as built-ins are
            here = median_seconds(
                functools.partial(call_method, in_here, params={}, timeout_s=60),
                frame,
                args.repeats,
            )
            process = MethodProcess(method, timeout_s=60)
            start = time.perf_counter()
            process.start()
            started = time.perf_counter() - start
            apart = median_seconds(functools.partial(process.run, params={}), frame, args.repeats)
            process.close()
            print(
                f"{name:>7}: {here * 1e3:7.1f} ms here, {apart * 1e3:7.1f} ms in its own process "
                f"(+{(apart - here) * 1e3:.1f} ms, ×{apart / here:.2f}); its start {started:.2f} s"
            )


if __name__ == "__main__":
    main()
