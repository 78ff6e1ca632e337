"""The sync on real footage and on hard simulated runs, against what each source's truth is.

    .venv/bin/python bench/sync_real.py [--seeds 1,2,3] [--skip gopro,sensorhex]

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
from pathlib import Path

import numpy as np

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate, truth_paths
from lbds.dataset.camera_sync import SyncResult, synchronise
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

    @property
    def error_ms(self) -> float:
        return self.value_ms - self.truth_ms

    @property
    def covers(self) -> str:
        if not np.isfinite(self.truth_ms) or not np.all(np.isfinite(self.ci_ms)):
            return "-"
        return "yes" if self.ci_ms[0] <= self.truth_ms <= self.ci_ms[1] else "NO"


def _timed(path: Path) -> tuple[SyncResult | None, float, str]:
    start = time.perf_counter()
    try:
        result = synchronise(path)
    except LbdsError as err:
        return None, time.perf_counter() - start, str(err).replace(str(path.parent) + "/", "")
    return result, time.perf_counter() - start, ""


def _stamp_rows(path: Path, source: str, quantity: str, truth_ms: float, mid: bool) -> Row:
    """A row for a recording whose frame stamps are device time = host stamps (an import):
    the exposure start (or mid-exposure) minus the middle frame's stamp."""
    result, sync_s, refusal = _timed(path)
    row = Row(source, quantity, truth_ms=truth_ms, sync_s=sync_s, refusal=refusal)
    if result is None:
        return row
    with Recording(path) as rec:
        camera = read_sensor_streams(rec).camera
    assert camera is not None
    # An import's frame stamps are ns on the host clock (device stamp = receive stamp).
    stamp = int(np.median(camera.device_timestamp))
    device = stamp / float(camera.tick_hz[0])
    host = (stamp - result.time_origin_ns) / 1e9
    clock = result.clocks["camera"]
    extra = clock.rate * device - host + (result.exposure_s / 2 if mid else 0.0)
    ci = result.camera_exposure_start_ci_s or (float("nan"), float("nan"))
    row.value_ms = (extra + result.camera_exposure_start_offset_s) * 1e3
    row.ci_ms = ((extra + ci[0]) * 1e3, (extra + ci[1]) * 1e3)
    _quality(row, result)
    return row


def _quality(row: Row, result: SyncResult) -> None:
    if result.shift is not None:
        row.peak, row.corr, row.pairs = (
            result.shift.peak_ratio,
            result.shift.correlation,
            result.shift.n_pairs,
        )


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


def _simulated_row(name: str, seed: int, duration_s: float, folder: Path) -> Row:
    out = folder / f"{name}-{seed}.mcap"
    sim = simulate(scenario(name, duration_s=duration_s), out=out, seed=seed)
    json_path, npz_path = truth_paths(out)
    truth = json.loads(json_path.read_text())
    result, sync_s, refusal = _timed(out)
    for path in (out, json_path, npz_path):
        path.unlink(missing_ok=True)
    row = Row(f"{name} s{seed}", "start err", truth_ms=0.0, sync_s=sync_s, refusal=refusal)
    if result is None:
        return row
    errors = compare(result, truth, sim.duration_s)
    # value: fitted − true at the frames' middle; interval around it (fitted − true ∈ …).
    row.value_ms = errors["camera_mid_s"] * 1e3
    row.ci_ms = (
        (errors["camera_mid_s"] + errors["ci_low_s"]) * 1e3,
        (errors["camera_mid_s"] + errors["ci_high_s"]) * 1e3,
    )
    _quality(row, result)
    return row


def _print(row: Row) -> None:
    name = f"{row.source:<20}{row.quantity:<18}"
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--skip", default="", help="comma list of euroc, gopro, sim, sensorhex")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    print(
        f"{'source':<20}{'quantity (ms)':<18}{'result':>9} {'95 % interval':>21}"
        f"{'truth':>22}{'error':>9}{'covers':>7}{'peak':>8}{'corr':>7}{'pairs':>6}{'sync s':>7}"
    )
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="sync-real-") as tmp:
        folder = Path(tmp)
        jobs: list[Callable[[], Row]] = []
        if "euroc" not in skip:
            for exposure in (0.002, 0.004):
                jobs.append(lambda e=exposure: _euroc(folder, EUROC, e, "", 0.0))
            jobs.append(lambda: _euroc(folder, _euroc_copy(folder, 10_000_000), 0.002, "+10ms", 10))
        if "gopro" not in skip:
            jobs.append(lambda: _gopro(folder))
        if "sim" not in skip:
            for seed in (int(s) for s in args.seeds.split(",")):
                jobs.append(lambda s=seed: _simulated_row("handheld-forward", s, 10.0, folder))
        if "sensorhex" not in skip:
            for name in ("sensorhex-08", "sensorhex-48"):
                jobs.append(lambda n=name: _simulated_row(n, 1, 12.0, folder))
        for job in jobs:
            for row in _rows(job):
                _print(row)
                rows.append(row)
    answered = [r for r in rows if not r.refusal and np.isfinite(r.truth_ms)]
    covered = sum(r.covers == "yes" for r in answered)
    print(
        f"\n{len(answered)} of {len(rows)} answered; the 95 % interval covers the truth in "
        f"{covered} of {len(answered)}; worst |error| "
        f"{max((abs(r.error_ms) for r in answered), default=float('nan')):.3f} ms"
    )


_pending: list[Row] = []


def _rows(job: Callable[[], Row]) -> list[Row]:
    first = job()
    out = [first, *_pending]
    _pending.clear()
    return out


def _euroc(folder: Path, source: Path, exposure: float, tag: str, truth_ms: float) -> Row:
    out = folder / f"euroc-{exposure}{tag}.mcap"
    import_recording(source, out=out, exposure_s=exposure)
    row = _stamp_rows(out, f"euroc-{exposure * 1e3:.0f}ms{tag}", "mid − stamp", truth_ms, mid=True)
    out.unlink()
    return row


def _gopro(folder: Path) -> Row:
    out = folder / "gopro.mcap"
    import_recording(GOPRO, out=out, exposure_s=None)
    truth, lo, hi = GOPRO_TRUTH_MS
    row = _stamp_rows(out, "gopro", "start − frame pt", truth, mid=False)
    row.truth_ci_ms = (lo, hi)
    shifted = folder / "gopro+23ms.mcap"
    _shift_imu(out, shifted, 23_000_000)
    later = _stamp_rows(shifted, "gopro+23ms", "start − frame pt", truth + 23.0, mid=False)
    later.truth_ci_ms = (lo + 23.0, hi + 23.0)
    _pending.append(later)
    out.unlink()
    shifted.unlink()
    return row


if __name__ == "__main__":
    main()
