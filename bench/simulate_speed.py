"""Seconds of simulation per simulated second, for each scenario of the virtual rig.

    .venv/bin/python bench/simulate_speed.py [--seed N] [--scenarios Sp05,sensorhex-48 ...]

Prints one row per scenario: simulated duration, frames, wall time, and the ratio wall/simulated
(below 1 means faster than real time), plus the Issue's sensorhex-48 budget of 60 s.
"""

import argparse
import tempfile
import time
from pathlib import Path

from lbds.acquire.virtual_rig.scenarios import SCENARIOS, scenario
from lbds.acquire.virtual_rig.simulate import simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    args = parser.parse_args()
    print(f"{'scenario':<14}{'simulated s':>12}{'frames':>8}{'wall s':>9}{'wall/sim':>10}")
    with tempfile.TemporaryDirectory() as folder:
        for name in args.scenarios.split(","):
            out = Path(folder) / f"{name}.mcap"
            start = time.perf_counter()
            result = simulate(scenario(name), out=out, seed=args.seed)
            wall = time.perf_counter() - start
            print(
                f"{name:<14}{result.duration_s:>12.1f}{result.frames:>8d}{wall:>9.1f}"
                f"{wall / result.duration_s:>10.2f}",
                flush=True,
            )
            out.unlink()


if __name__ == "__main__":
    main()
