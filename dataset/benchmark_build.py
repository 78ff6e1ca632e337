"""``lbds build-benchmark``: every split (docs/architecture.md, "Splits") from the virtual rig.

For each split, its recordings are simulated (``OUT/recordings/``), synchronised
(``RUN.sync.json`` beside each) and exported (``OUT/<split>.h5``):

* ``Sp02 … Sp13``: the rail at 2 … 13 cm/s (Table 4.1), one sequence per scene; the thesis
  repeated the checkerboard runs with the pebble-stone and prismatic-objects scenes (§4.2).
* ``zoom``: the rail towards the checkerboard (§4.3), spatially varying blur.
* ``SensoRHex``: the robot at 8 … 48 cm/s (Table 4.3), one sequence per speed.

Resumable: a step whose output exists and is complete is skipped (a recording is complete when
its truth file, written last, exists and the MCAP has its summary; a split is renamed into place
only when finished and is redone when older than one of its recordings).
"""

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate, truth_paths
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import export_split
from lbds.schemas.errors import ConfigError, LbdsError
from lbds.schemas.recording.reader import Recording

log = logging.getLogger(__name__)

#: ``progress(step, done, total)`` with the step's description.
Progress = Callable[[str, int, int], None]

RAIL_SPEEDS = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13")
RAIL_SCENES = ("checkerboard", "pebble", "prismatic")
ROBOT_RUNS = tuple(f"sensorhex-{v}" for v in ("08", "12", "16", "22", "35", "48"))
SPLITS = (*RAIL_SPEEDS, "zoom", "SensoRHex")


@dataclass(frozen=True)
class PlannedRun:
    """One recording of a split: scenario, scene, and its sequence name."""

    scenario: str
    scene: str

    @property
    def name(self) -> str:
        return f"{self.scenario}-{self.scene}"


def split_runs(split: str, *, scenes: Sequence[str] | None = None) -> list[PlannedRun]:
    """The recordings a split is made of."""
    if split in RAIL_SPEEDS:
        return [PlannedRun(split, scene) for scene in scenes or RAIL_SCENES]
    if split == "zoom":
        return [PlannedRun("zoom", "checkerboard")]
    if split == "SensoRHex":
        return [PlannedRun(name, "checkerboard") for name in ROBOT_RUNS]
    raise ConfigError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")


def _complete(recording: Path) -> bool:
    if not recording.exists() or not truth_paths(recording)[0].exists():
        return False
    try:
        Recording(recording).close()
    except LbdsError:
        return False
    return True


def build_benchmark(
    out: Path,
    *,
    seed: int = 0,
    splits: Sequence[str] = SPLITS,
    scenes: Sequence[str] | None = None,
    robot_duration_s: float | None = None,
    progress: Progress | None = None,
) -> list[Path]:
    """Simulate, synchronise and export the splits; skip what a previous run finished.

    Args:
        out: the folder: ``<split>.h5`` and ``recordings/``.
        seed: seed of every simulation (each run's randomness also follows its name).
        splits: which splits (default all of :data:`SPLITS`).
        scenes: the rail sets' scenes (default :data:`RAIL_SCENES`).
        robot_duration_s: cut the robot runs to this (default Table 4.3's durations).
        progress: ``progress(step, done, total)``.

    Returns:
        The split files, in ``splits`` order.
    """
    plans = {split: split_runs(split, scenes=scenes) for split in splits}
    folder = out / "recordings"
    folder.mkdir(parents=True, exist_ok=True)
    total = sum(len(runs) for runs in plans.values())
    done = 0
    written: list[Path] = []
    for split, runs in plans.items():
        recordings = []
        for run in runs:
            recording = folder / f"{run.name}.mcap"
            _simulate(run, recording, seed=seed, duration_s=robot_duration_s, progress=progress)
            _synchronise(recording)
            recordings.append(recording)
            done += 1
            if progress is not None:
                progress(f"{split}: {run.name} ready", done, total)
        target = out / f"{split}.h5"
        newest = max(r.stat().st_mtime for r in recordings)
        if target.exists() and target.stat().st_mtime >= newest:
            log.info("%s exists and is newer than its recordings; kept", target)
        else:
            export_split(
                recordings,
                split=split,
                out=target,
                names=[run.name for run in runs],
                description=f"lbds build-benchmark, virtual rig, seed {seed}",
                progress=progress,
            )
        written.append(target)
    return written


def _simulate(
    run: PlannedRun,
    recording: Path,
    *,
    seed: int,
    duration_s: float | None,
    progress: Progress | None,
) -> None:
    if _complete(recording):
        log.info("%s exists; kept", recording)
        return
    robot = run.scenario.startswith("sensorhex")
    chosen = scenario(run.scenario, scene=run.scene, duration_s=duration_s if robot else None)
    simulate(
        chosen,
        out=recording,
        seed=seed,
        progress=None
        if progress is None
        else lambda _stage, d, n: progress(f"simulating {run.name}", d, n),
    )


def _synchronise(recording: Path) -> None:
    target = recording.with_name(recording.stem + ".sync.json")
    if target.exists() and target.stat().st_mtime >= recording.stat().st_mtime:
        return
    document = synchronise(recording).to_json()
    partial = target.with_name(target.name + ".partial")
    partial.write_text(json.dumps(document, indent=1))
    partial.replace(target)
