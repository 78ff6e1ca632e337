"""The sync on real footage and on hard simulated runs, against what each source's truth is.

    .venv/bin/python bench/sync_real.py [--seeds 1,2,3] [--skip gopro,sensorhex] [--compare-models]

Per source, one row: the camera's exposure timing ``lbds sync`` finds (through
:func:`lbds.dataset.camera_sync.synchronise`, the library the CLI calls; the import through
:func:`lbds.dataset.importers.import_recording`), its 95 % interval, the truth where known, the
error and whether the interval covers the truth; or the refusal's line.

* ``euroc-2ms``, ``euroc-4ms``: the EuRoC V1_01 sample (``tests/data/fixtures/euroc-v101-micro``)
  imported with ``--exposure`` 0.002 and 0.004. Quantity: mid-exposure − image stamp at the
  middle frame (the camera's rate is 1, so every frame alike). Truth 0 (the VI-Sensor stamps the
  middle of the exposure; the fixture README: within about 1 ms).
* ``euroc+10ms``: the same folder with every IMU stamp + 10 ms (2 ms exposure). Truth +10 ms.
* ``gopro``: the GoPro MAX clip (``tests/data/fixtures/gopro-max-heromode``) imported with no
  option. Quantity: exposure start − the frame's presentation time (lbds places the image at the
  exposure's centroid, the README's independent estimate puts what frame k shows at its
  presentation time + half its exposure + 12.8 ms, so the start at +12.8 ms, 12.4 … 13.1).
* ``gopro+23ms``: its imported recording rewritten (lbds's own writer) with every Imu message's
  stamp and times + 23 ms. Truth +35.8 ms.
* ``handheld-forward``: the virtual rig carried forward (10 s, seeds ``--seeds``). Quantity: the
  exposure start's error at the middle of the frames' span against the truth JSON, as
  ``bench/sync_accuracy.py`` compares (its :func:`compare`).
* ``sensorhex-08``, ``sensorhex-48``: two SensoRHex runs (12 s, seed 1), the same comparison.

With ``--short-clips N`` only short clips of strong motion (sensorhex-35 and -48, 1.3 s with
the camera at 7 fps: 9 frames, 8 pairs; seeds 1..N), to count how often the interval of a sync
from a few pairs covers the truth.

With ``--compare-models`` every source (but the GoPro clip, refused for its in-camera
stabilisation whatever the model) is synchronised once per variant of :data:`VARIANTS`: the
per-pair rotation fit (:func:`lbds.dataset.image_rotations.pair_rotation`'s ``model``:
homography projected onto SO(3), essential matrix, GRIC's choice of the two per pair) and the
image bias fitted with the shift (none, one per clip, one per 2 s), the default marked ``*``;
then per variant the sources answered, how many intervals cover the truth and the worst error.

Temporary files are written under one temporary folder, deleted at the end.
"""

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate, truth_paths
from lbds.dataset.camera_sync import IMAGE_BIAS_WINDOW_S, SyncResult, synchronise
from lbds.dataset.importers import import_recording
from lbds.schemas.errors import LbdsError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.recording.writer import RecordingWriter
from lbds.schemas.topics import Topic

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sync_accuracy import compare

ROOT = Path(__file__).resolve().parents[1]
EUROC = ROOT / "tests" / "data" / "fixtures" / "euroc-v101-micro"
GOPRO = ROOT / "tests" / "data" / "fixtures" / "gopro-max-heromode" / "max-heromode.mp4"
GOPRO_TRUTH_MS = (12.8, 12.4, 13.1)
IMU_MESSAGE_TYPE = "sensor_msgs/msg/Imu"

#: (label, rotation_model, image_bias_window_s) of ``--compare-models``.
VARIANTS: tuple[tuple[str, str, float | None], ...] = (
    ("H, no bias", "homography", None),
    ("H, bias/clip", "homography", float("inf")),
    ("H, bias/2 s", "homography", 2.0),
    ("E, bias/clip", "essential", float("inf")),
    ("GRIC, bias/clip", "gric", float("inf")),
)
DEFAULT_MODEL = "homography"
#: ``--short-clips``: each clip's length (s) and its camera's true rate (fps): 9 frames.
SHORT_S, SHORT_FPS = 1.3, 7.0


@dataclass
class Row:
    """One source's result (or refusal) against its truth, ms."""

    source: str
    quantity: str
    value_ms: float = float("nan")
    ci_ms: tuple[float, float] = (float("nan"), float("nan"))
    truth_ms: float = float("nan")
    truth_ci_ms: tuple[float, float] | None = None
    peak: float = float("nan")
    corr: float = float("nan")
    pairs: int = 0
    sync_s: float = float("nan")
    refusal: str = ""
    variant: str = ""

    @property
    def error_ms(self) -> float:
        return self.value_ms - self.truth_ms

    @property
    def covers(self) -> str:
        if not np.isfinite(self.truth_ms) or not np.all(np.isfinite(self.ci_ms)):
            return "-"
        return "yes" if self.ci_ms[0] <= self.truth_ms <= self.ci_ms[1] else "NO"


def _euroc_copy(folder: Path, shift_ns: int) -> Path:
    copy = folder / f"euroc{shift_ns:+d}"
    shutil.copytree(EUROC, copy)
    csv = copy / "mav0" / "imu0" / "data.csv"
    csv.chmod(0o644)
    lines = []
    for line in csv.read_text().splitlines():
        if line and not line.startswith("#"):
            stamp, rest = line.split(",", 1)
            line = f"{int(stamp) + shift_ns},{rest}"
        lines.append(line)
    csv.write_text("\n".join(lines) + "\n")
    return copy


def _shift_imu(source: Path, out: Path, shift_ns: int) -> None:
    """Rewrite a recording with every ``sensor_msgs/msg/Imu`` message ``shift_ns`` later (its
    ``header.stamp`` and both MCAP times), everything else copied as it is."""
    from mcap.reader import make_reader

    with Recording(source) as rec:
        metadata = rec.metadata(checked=False)
    with open(source, "rb") as f, RecordingWriter(out) as writer:
        for name, record in metadata.items():
            writer.add_metadata(name, record)
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None
            data, log_ns, pub_ns = bytes(message.data), message.log_time, message.publish_time
            if schema.name == IMU_MESSAGE_TYPE:
                # CDR: 4 encapsulation bytes, then header.stamp (int32 sec, uint32 nanosec).
                sec = int.from_bytes(data[4:8], "little", signed=True)
                nsec = int.from_bytes(data[8:12], "little")
                total = sec * 1_000_000_000 + nsec + shift_ns
                stamp = total // 1_000_000_000, total % 1_000_000_000
                data = (
                    data[:4]
                    + stamp[0].to_bytes(4, "little", signed=True)
                    + stamp[1].to_bytes(4, "little")
                    + data[12:]
                )
                log_ns, pub_ns = log_ns + shift_ns, pub_ns + shift_ns
            writer.write_cdr(
                Topic(channel.topic, schema.name, ""),
                data,
                log_time_ns=log_ns,
                publish_time_ns=pub_ns,
                sequence=message.sequence,
            )


@dataclass
class Source:
    """A recording to synchronise, with its truth and how a result is compared with it."""

    name: str
    quantity: str
    path: Path
    truth_ms: float
    evaluate: Callable[[SyncResult, Row], None]
    truth_ci_ms: tuple[float, float] | None = None


def _sync_row(source: Source, variant: tuple[str, str, float | None]) -> Row:
    """Synchronise ``source`` with one variant; the row of its result or refusal."""
    label, model, bias = variant
    row = Row(source.name, source.quantity, truth_ms=source.truth_ms, variant=label)
    row.truth_ci_ms = source.truth_ci_ms
    start = time.perf_counter()
    try:
        result = synchronise(source.path, rotation_model=model, image_bias_window_s=bias)
    except LbdsError as err:
        row.refusal = str(err).replace(str(source.path.parent) + "/", "")
        result = None
    row.sync_s = time.perf_counter() - start
    if result is not None:
        source.evaluate(result, row)
        if result.shift is not None:
            row.peak, row.corr = result.shift.peak_ratio, result.shift.correlation
            row.pairs = result.shift.n_pairs
    return row


def _stamp_evaluator(path: Path, *, mid: bool) -> Callable[[SyncResult, Row], None]:
    """For a recording whose frame stamps are device time = host stamps (an import): the
    exposure start (or mid-exposure) minus the middle frame's stamp."""
    with Recording(path) as rec:
        camera = read_sensor_streams(rec).camera
    assert camera is not None
    stamp = int(np.median(camera.device_timestamp))
    device = stamp / float(camera.tick_hz[0])

    def evaluate(result: SyncResult, row: Row) -> None:
        host = (stamp - result.time_origin_ns) / 1e9
        extra = result.clocks["camera"].rate * device - host
        extra += result.exposure_s / 2 if mid else 0.0
        ci = result.camera_exposure_start_ci_s or (float("nan"), float("nan"))
        row.value_ms = (extra + result.camera_exposure_start_offset_s) * 1e3
        row.ci_ms = ((extra + ci[0]) * 1e3, (extra + ci[1]) * 1e3)

    return evaluate


def _euroc(folder: Path, source: Path, exposure: float, tag: str, truth_ms: float) -> Source:
    out = folder / f"euroc-{exposure}{tag}.mcap"
    import_recording(source, out=out, exposure_s=exposure)
    name = f"euroc-{exposure * 1e3:.0f}ms{tag}"
    return Source(name, "mid − stamp", out, truth_ms, _stamp_evaluator(out, mid=True))


def _gopro(folder: Path) -> list[Source]:
    out = folder / "gopro.mcap"
    import_recording(GOPRO, out=out, exposure_s=None)
    truth, lo, hi = GOPRO_TRUTH_MS
    shifted = folder / "gopro+23ms.mcap"
    _shift_imu(out, shifted, 23_000_000)
    quantity = "start − frame pt"
    return [
        Source("gopro", quantity, out, truth, _stamp_evaluator(out, mid=False), (lo, hi)),
        Source(
            "gopro+23ms", quantity, shifted, truth + 23.0,
            _stamp_evaluator(shifted, mid=False), (lo + 23.0, hi + 23.0),
        ),
    ]  # fmt: skip


def _simulated(
    name: str, seed: int, duration_s: float, folder: Path, true_fps: float | None = None
) -> Source:
    out = folder / f"{name}-{seed}-{true_fps}.mcap"
    sim = simulate(scenario(name, duration_s=duration_s, true_fps=true_fps), out=out, seed=seed)
    truth = json.loads(truth_paths(out)[0].read_text())

    def evaluate(result: SyncResult, row: Row) -> None:
        errors = compare(result, truth, sim.duration_s)
        # value: fitted − true at the frames' middle; interval around it (fitted − true ∈ …).
        mid = errors["camera_mid_s"]
        row.value_ms = mid * 1e3
        row.ci_ms = ((mid + errors["ci_low_s"]) * 1e3, (mid + errors["ci_high_s"]) * 1e3)

    fps = "" if true_fps is None else f" {true_fps:g}fps"
    return Source(f"{name} s{seed}{fps}", "start err", out, 0.0, evaluate)


def _print(row: Row, *, with_variant: bool) -> None:
    name = f"{row.source:<22}" + (f"{row.variant:<17}" if with_variant else "")
    name += f"{row.quantity:<18}"
    if row.refusal:
        print(f"{name}REFUSED ({row.sync_s:.1f} s): {row.refusal}", flush=True)
        return
    truth = f"{row.truth_ms:+.2f}"
    if row.truth_ci_ms is not None:
        truth += f" ({row.truth_ci_ms[0]:+.1f} … {row.truth_ci_ms[1]:+.1f})"
    print(
        f"{name}{row.value_ms:+9.3f} [{row.ci_ms[0]:+8.3f} … {row.ci_ms[1]:+8.3f}]"
        f"{truth:>22}{row.error_ms:+9.3f}{row.covers:>7}{row.peak:>8.1f}{row.corr:>7.3f}"
        f"{row.pairs:>6}{row.sync_s:>7.1f}",
        flush=True,
    )


def _summary(rows: list[Row], label: str = "") -> str:
    answered = [r for r in rows if not r.refusal and np.isfinite(r.truth_ms)]
    covered = sum(r.covers == "yes" for r in answered)
    worst = max((abs(r.error_ms) for r in answered), default=float("nan"))
    return (
        f"{label}{len(answered)} of {len(rows)} answered; the 95 % interval covers the truth in "
        f"{covered} of {len(answered)}; worst |error| {worst:.3f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--skip", default="", help="comma list of euroc, gopro, sim, sensorhex")
    parser.add_argument(
        "--compare-models", action="store_true", help="every source with every VARIANTS entry"
    )
    parser.add_argument(
        "--short-clips",
        type=int,
        default=0,
        metavar="N",
        help="only short clips: sensorhex-35 and -48, 1.3 s at 7 fps (8 pairs), seeds 1..N",
    )
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    if args.short_clips:
        skip |= {"euroc", "gopro", "sim", "sensorhex"}
    default = next(v for v in VARIANTS if v[1:] == (DEFAULT_MODEL, IMAGE_BIAS_WINDOW_S))
    variants = VARIANTS if args.compare_models else (default,)
    if args.compare_models:
        skip.add("gopro")
    print(
        f"{'source':<22}" + (f"{'variant':<17}" if args.compare_models else "")
        + f"{'quantity (ms)':<18}{'result':>9} {'95 % interval':>21}"
        f"{'truth':>22}{'error':>9}{'covers':>7}{'peak':>8}{'corr':>7}{'pairs':>6}{'sync s':>7}"
    )  # fmt: skip
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="sync-real-") as tmp:
        folder = Path(tmp)
        jobs: list[Callable[[], Source | list[Source]]] = []
        if "euroc" not in skip:
            for exposure in (0.002, 0.004):
                jobs.append(partial(_euroc, folder, EUROC, exposure, "", 0.0))
            jobs.append(lambda: _euroc(folder, _euroc_copy(folder, 10_000_000), 0.002, "+10ms", 10))
        if "gopro" not in skip:
            jobs.append(lambda: _gopro(folder))
        if "sim" not in skip:
            for seed in (int(s) for s in args.seeds.split(",")):
                jobs.append(partial(_simulated, "handheld-forward", seed, 10.0, folder))
        if "sensorhex" not in skip:
            for name in ("sensorhex-08", "sensorhex-48"):
                jobs.append(partial(_simulated, name, 1, 12.0, folder))
        for seed in range(1, args.short_clips + 1):
            for name in ("sensorhex-35", "sensorhex-48"):
                jobs.append(partial(_simulated, name, seed, SHORT_S, folder, SHORT_FPS))
        for job in jobs:
            made = job()
            sources = made if isinstance(made, list) else [made]
            for source in sources:
                for variant in variants:
                    row = _sync_row(source, variant)
                    _print(row, with_variant=args.compare_models)
                    rows.append(row)
            for source in sources:  # its recording and truth files
                for path in source.path.parent.glob(source.path.stem + ".*"):
                    path.unlink()
    print()
    for variant in variants:
        label = f"{variant[0]}{' *' if variant == default else ''}: " if args.compare_models else ""
        print(_summary([r for r in rows if r.variant == variant[0]], label))


if __name__ == "__main__":
    main()
