"""Every command under bad input, faults and a full disk (issue "nothing lost, nothing silently
wrong"): one line on stderr, exit status 1, and the inputs' bytes unchanged.

Run as users run lbds: the installed script in a subprocess. Each test names the row of the
issue's table it covers. Disk-full and read-only cases need a small tmpfs (root may mount one);
where the machine does not allow it they are skipped, and the patched-``ENOSPC`` tests in
tests/acquire/test_recover.py and tests/dataset/ cover the same code.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lbds.schemas.recording.reader import Recording

LBDS = str(Path(sys.executable).with_name("lbds"))


def lbds(*args: str | Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def one_line_error(
    result: subprocess.CompletedProcess[str], *expected: str, live: bool = False
) -> str:
    """Assert exit 1 and exactly one ``lbds: error:`` line containing every ``expected``.

    Args:
        live: the command showed a live view (``lbds record``) and logged warnings on stderr
            before it failed; the error must then be its last line.
    """
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    errors = [line for line in lines if "lbds: error:" in line]
    assert len(errors) == 1 and lines[-1].startswith("lbds: error: "), result.stderr[-2000:]
    assert live or len(lines) == 1, result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    for text in expected:
        assert text in lines[-1], (text, lines[-1])
    return lines[-1]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def leftovers(folder: Path) -> list[str]:
    """Temporary files an output left behind (there must be none)."""
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".partial"))


# --- shared inputs -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run(robot_run: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the simulated robot run, its sync result beside it."""
    folder = tmp_path_factory.mktemp("bad-input")
    path = folder / "in.mcap"
    shutil.copyfile(robot_run.recording, path)
    assert lbds("sync", path, "--out", folder / "in.sync.json").returncode == 0
    return path


@pytest.fixture(scope="module")
def split(run: Path) -> Path:
    """The run's export (a valid split)."""
    path = run.with_name("in.h5")
    result = lbds("export", run, "--split", "SensoRHex", "--out", path)
    assert result.returncode == 0, result.stderr
    return path


def _mount_tmpfs(folder: Path, options: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True
    )
    return done.returncode == 0


@pytest.fixture
def full_disk(tmp_path: Path) -> Iterator[Path]:
    """A 20 MB tmpfs (as in the issue); skipped where the machine cannot mount one."""
    folder = tmp_path / "small-disk"
    if not _mount_tmpfs(folder, "size=20m"):
        pytest.skip("cannot mount a tmpfs here (needs root); patched-ENOSPC tests cover it")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def fill(folder: Path, leave_bytes: int) -> None:
    """Fill a tmpfs until ``leave_bytes`` are free."""
    free = shutil.disk_usage(folder).free
    with (folder / "filler").open("wb") as sink:
        sink.truncate(0)
        sink.write(b"\0" * max(free - leave_bytes, 0))


@pytest.fixture
def readonly_folder(tmp_path: Path) -> Iterator[Path]:
    """A folder nobody may write: mode 0555, or for root (who ignores modes) a read-only tmpfs."""
    folder = tmp_path / "read-only"
    if os.geteuid() != 0:
        folder.mkdir()
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    if not _mount_tmpfs(folder, "ro,size=1m"):
        pytest.skip("root ignores file modes and no read-only tmpfs can be mounted here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


# --- row 1, 2: an output that is an input ------------------------------------------------------


def test_row1_no_command_writes_over_its_input(run: Path, split: Path, tmp_path: Path) -> None:
    before = sha256(run)
    hard = tmp_path / "hard.json"
    os.link(run, hard)
    soft = tmp_path / "soft.h5"
    soft.symlink_to(run)
    rig_named = tmp_path / "rig.yaml"
    os.link(run, rig_named)
    cases = [
        (("sync", run, "--out", run), "--out"),
        (("sync", run, "--out", hard), "that is the input"),
        (("sync", run, "--out", tmp_path / "s.json", "--plot", run), "--plot"),
        (("export", run, "--split", "SensoRHex", "--out", run), ".h5"),
        (("export", run, "--split", "SensoRHex", "--out", soft), "that is the input"),
        (("emulate", "sensorhex-08", "--rig-out", run), ".yaml"),
        (("emulate", "sensorhex-08", "--rig-out", rig_named), "is not a rig file"),
        (("recover", run, "--out", run), "that is the input"),
        (("bench", split, "--out", split), "that is the input"),
    ]
    for args, expected in cases:
        one_line_error(lbds(*args), expected)
        assert sha256(run) == before, args
    assert leftovers(run.parent) == [] and leftovers(tmp_path) == []


def test_row2_view_with_the_recording_as_its_sync(run: Path) -> None:
    line = one_line_error(lbds("view", run, "--sync", run, "--no-browser"), "--sync")
    assert f"--out {run}" not in line  # it must not tell the user to destroy the recording


# --- row 3, 4: record and recover over existing files ------------------------------------------


def test_row3_record_keeps_an_existing_recording(run: Path, tmp_path: Path) -> None:
    existing = tmp_path / "existing.mcap"
    shutil.copyfile(run, existing)
    before = sha256(existing)
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        "devices:\n  fog: {backend: fog_vg941, port: " + str(tmp_path / "no-such-tty") + "}\n"
    )
    one_line_error(lbds("record", "--rig", rig, "--out", existing, "--duration", "1"), "exists")
    assert sha256(existing) == before
    result = lbds("record", "--rig", rig, "--out", existing, "--duration", "1", "--overwrite")
    one_line_error(result, "no device delivered any data", "left as it was", live=True)
    assert sha256(existing) == before and leftovers(tmp_path) == []


def test_row4_recover_onto_a_hard_link_of_its_input(run: Path, tmp_path: Path) -> None:
    before = sha256(run)
    hard = tmp_path / "hard.mcap"
    os.link(run, hard)
    one_line_error(lbds("recover", run, "--out", hard), "that is the input")
    assert sha256(run) == before and hard.exists()


# --- row 5, 8: recovered recordings ------------------------------------------------------------


def test_row5_a_recovered_truncated_recording_syncs_and_exports(run: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run.read_bytes()[: int(run.stat().st_size * 0.83)])
    fixed = tmp_path / "fixed.mcap"
    assert lbds("recover", cut, "--out", fixed).returncode == 0
    result = lbds("sync", fixed, "--out", tmp_path / "fixed.sync.json")
    assert result.returncode == 0, result.stderr
    result = lbds("export", fixed, "--split", "SensoRHex", "--out", tmp_path / "fixed.h5")
    assert result.returncode == 0, result.stderr


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    with Recording(path) as rec:
        return sorted(
            (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
            for c in rec.summary.chunk_indexes
        )


def test_row8_random_bytes_in_a_middle_chunk(run: Path, tmp_path: Path) -> None:
    """The acceptance check: 5000 random bytes in one middle chunk of a 30-chunk recording."""
    original = tmp_path / "whole.mcap"
    result = lbds("simulate", "sensorhex-08", "--duration", "4", "--out", original)
    assert result.returncode == 0, result.stderr
    chunks = _chunk_offsets(original)
    assert len(chunks) == 30
    start, end = chunks[15]
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(original.read_bytes())
    where = (start + end) // 2 - 2500
    data[where : where + 5000] = np.random.default_rng(9).bytes(5000)
    damaged.write_bytes(bytes(data))
    before = sha256(damaged)
    for command in ("info", "sync"):
        args = (command, damaged) if command == "info" else (command, damaged, "--out", "x.json")
        one_line_error(lbds(*args), "lbds recover")
    fixed = tmp_path / "fixed.mcap"
    result = lbds("recover", damaged, "--out", fixed)
    assert result.returncode == 0, result.stderr
    assert sha256(damaged) == before
    with Recording(original) as whole, Recording(fixed) as kept:
        total = sum(t.message_count for t in whole.topics.values())
        recovered = sum(t.message_count for t in kept.topics.values())
    # one chunk of 30 lost, not everything after it
    assert total * 0.9 < recovered < total
    assert lbds("sync", fixed, "--out", tmp_path / "fixed.sync.json").returncode == 0
    result = lbds("export", fixed, "--split", "SensoRHex", "--out", tmp_path / "fixed.h5")
    assert result.returncode == 0, result.stderr


# --- row 6: refuse rather than guess -----------------------------------------------------------


def _flat_images(topic: str, data: bytes) -> bytes:
    """Every image's pixels set to grey 128 (a uint8 sequence is the last field of Image)."""
    if topic != "/camera/image_raw":
        return data
    n = 1280 * 960
    return data[:-n] + bytes([128]) * n


def test_row6_sync_refuses_flat_images_and_no_images(
    run: Path, tmp_path: Path, rewrite_recording: Any
) -> None:
    flat = rewrite_recording(run, tmp_path / "flat.mcap", payload=_flat_images)
    one_line_error(lbds("sync", flat, "--out", tmp_path / "flat.sync.json"), "frame pairs")
    assert not (tmp_path / "flat.sync.json").exists()
    blind = rewrite_recording(
        run, tmp_path / "blind.mcap", keep=lambda topic, _: topic != "/camera/image_raw"
    )
    one_line_error(lbds("sync", blind, "--out", tmp_path / "blind.sync.json"), "image")


# --- row 7, 16: bench on splits that fail validation -------------------------------------------


def _broken_split(split: Path, target: Path, how: str) -> Path:
    shutil.copyfile(split, target)
    with h5py.File(target, "r+") as h5:
        sequence = next(iter(h5["sequences"].values()))
        if how == "offsets":
            offsets = sequence["corners/offsets"][()]
            offsets[3] = offsets[-1] + 5  # past the last corner: frame 3's corners run off the end
            sequence["corners/offsets"][...] = offsets
        elif how == "no frames":
            del sequence["frames/blurred"]
        elif how == "few kernels":
            kernels = sequence["psf/kernels"][:-2]
            del sequence["psf/kernels"]
            sequence.create_dataset("psf/kernels", data=kernels)
        elif how == "nan corners":
            points = sequence["corners/points"][()]
            points[5] = np.nan
            sequence["corners/points"][...] = points
    return target


@pytest.mark.parametrize("how", ["offsets", "no frames", "few kernels"])
def test_rows7_16_bench_refuses_a_split_that_fails_validate(
    split: Path, tmp_path: Path, how: str
) -> None:
    broken = _broken_split(split, tmp_path / "Broken.h5", how)
    before = sha256(broken)
    result = lbds("bench", broken, "--out", tmp_path / "report", "--scheduler", "synchronous")
    one_line_error(result, str(broken), "lbds validate")
    assert sha256(broken) == before and not (tmp_path / "report" / "results.json").exists()


# --- row 9: a full disk ------------------------------------------------------------------------


def test_row9_a_full_disk_is_one_line_and_leaves_no_half_file(
    run: Path, split: Path, full_disk: Path
) -> None:
    before = sha256(run)
    cases = [
        ("simulate", "sensorhex-08", "--duration", "4", "--out", full_disk / "sim.mcap"),
        ("export", run, "--split", "SensoRHex", "--out", full_disk / "x.h5"),
        ("recover", run, "--out", full_disk / "rec.mcap"),
    ]
    for args in cases:
        one_line_error(lbds(*args), "no space left on")
        assert leftovers(full_disk) == [], args
        assert not Path(args[-1]).exists(), args
    fill(full_disk, leave_bytes=0)
    small = [
        ("sync", run, "--out", full_disk / "s.json"),
        ("bench", split, "--out", full_disk / "report", "--scheduler", "synchronous"),
        ("emulate", "sensorhex-08", "--rig-out", full_disk / "rig.yaml"),
    ]
    for args in small:
        one_line_error(lbds(*args, "--frames", "1") if args[0] == "bench" else lbds(*args),
                       "no space left on")  # fmt: skip
        assert leftovers(full_disk) == [], args
    assert sha256(run) == before


def test_row9_record_onto_a_full_disk_keeps_what_it_recorded(
    tmp_path: Path, full_disk: Path
) -> None:
    rig = tmp_path / "rig.yaml"
    emulator = subprocess.Popen(
        [LBDS, "emulate", "sensorhex-08", "--rig-out", str(rig), "--natnet-port", "0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120  # the emulator's start-up is not what this row tests
        while not rig.exists() and emulator.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        fill(full_disk, leave_bytes=6_000_000)
        out = full_disk / "run.mcap"
        result = lbds(  # the free-space guard off: this row is the disk that does fill up
            "record", "--rig", rig, "--out", out, "--duration", "60", "--min-free", "0",
            timeout=120,
        )  # fmt: skip
        line = one_line_error(result, "no space left on", "lbds recover", live=True)
        assert str(out) in line
    finally:
        emulator.terminate()
        emulator.wait(timeout=30)
    fixed = tmp_path / "fixed.mcap"
    assert lbds("recover", out, "--out", fixed).returncode == 0
    with Recording(fixed) as rec:
        assert rec.topics["/fog"].message_count > 100  # what reached the disk is kept


# --- row 10: calibration metadata --------------------------------------------------------------


@pytest.mark.parametrize(
    ("calibration", "expected"),
    [
        ({"camera_matrix": "[[1, 2], [3"}, "is not JSON"),
        ({"camera_matrix": "[[1720.4, 0], [0, 1720.4]]"}, "shape (2, 2)"),
        ({"camera_matrix": "[[0, 0, 0], [0, 0, 0], [0, 0, 0]]"}, "is not a camera matrix"),
        ({"R_camera_fog": "[[NaN, 0, 0], [0, 1, 0], [0, 0, 1]]"}, "NaN"),
    ],
)
def test_row10_bad_calibration_metadata(
    run: Path, tmp_path: Path, rewrite_recording: Any, calibration: dict[str, str], expected: str
) -> None:
    with Recording(run) as rec:
        record = {k: json.dumps(v) for k, v in rec.metadata()["lbds.calibration"].items()}
    bad = rewrite_recording(
        run, tmp_path / "bad.mcap", metadata={"lbds.calibration": record | calibration}
    )
    before = sha256(bad)
    for args in (
        ("info", bad),
        ("sync", bad, "--out", tmp_path / "bad.sync.json"),
        ("export", bad, "--split", "SensoRHex", "--out", tmp_path / "bad.h5"),
        ("view", bad, "--no-browser"),
    ):
        one_line_error(lbds(*args), "calibration", expected)
    assert sha256(bad) == before


# --- row 11: read-only folders -----------------------------------------------------------------


def test_row11_outputs_in_a_read_only_folder(run: Path, readonly_folder: Path) -> None:
    before = sha256(run)
    for args in (
        ("sync", run, "--out", readonly_folder / "s.json"),
        ("sync", run, "--out", run.with_name("ok.sync.json"), "--plot", readonly_folder / "p.png"),
        ("recover", run, "--out", readonly_folder / "r.mcap"),
        ("emulate", "sensorhex-08", "--rig-out", readonly_folder / "rig.yaml"),
        ("build-benchmark", "--out", readonly_folder / "splits", "--splits", "Sp02"),
        ("demo", "--out", readonly_folder / "demo"),
    ):
        one_line_error(lbds(*args), "cannot write", str(readonly_folder))
    assert sha256(run) == before


# --- rows 12-15, 18: options and rig files -----------------------------------------------------


def test_row12_seeds_out_of_range(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    for command in (
        ("simulate", "Sp05", "--out", out),
        ("emulate", "sensorhex-08", "--rig-out", tmp_path / "rig.yaml"),
        ("build-benchmark", "--out", tmp_path / "splits"),
        ("demo", "--out", tmp_path / "demo"),
    ):
        for seed in ("-1", str(2**32)):
            one_line_error(lbds(*command, "--seed", seed), "--seed", seed)
    assert not any(tmp_path.iterdir())
    # the largest seed is a seed like any other (its time origin fits int64 nanoseconds)
    result = lbds("simulate", "sensorhex-08", "--duration", "1", "--seed", str(2**32 - 1),
                  "--out", out)  # fmt: skip
    assert result.returncode == 0, result.stderr
    with Recording(out) as rec:
        assert 1.3e18 < rec.start_ns < 2.3e18


@pytest.mark.parametrize(
    ("param", "expected"),
    [
        ("wiener.nsr=abc", "give a number"),
        ("wiener.nsr=", "give a number"),
        ("wiener.nsr=NaN", "give a value from"),
        ("rl.iterations=2.5", "whole number"),
        ("rl.iterations=1e9", "give a value from 1 to 1000"),
        ("mid.mode=fast", "choose one of rl, select, regularised"),
    ],
)
def test_row13_bench_parameters_of_the_wrong_type_or_range(
    split: Path, tmp_path: Path, param: str, expected: str
) -> None:
    result = lbds("bench", split, "--out", tmp_path / "r", "--methods", "wiener,rl,mid",
                  "--param", param)  # fmt: skip
    one_line_error(result, "--param", expected)


def test_row14_view_ports_out_of_range(run: Path) -> None:
    for port in ("99999", "-1"):
        one_line_error(lbds("view", run, "--port", port, "--no-browser"), "--port", port)


def test_row15_rig_files_with_bad_values_or_bytes(tmp_path: Path) -> None:
    bad_baud = tmp_path / "baud.yaml"
    bad_baud.write_text("devices:\n  fog: {backend: fog_vg941, port: /dev/null, baud: fast}\n")
    one_line_error(lbds("record", "--rig", bad_baud, "--out", tmp_path / "a.mcap"),
                   "device 'fog'", "fast")  # fmt: skip
    noise = tmp_path / "noise.yaml"
    noise.write_bytes(np.random.default_rng(3).bytes(500))
    one_line_error(lbds("record", "--rig", noise, "--out", tmp_path / "b.mcap"), str(noise))
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


def test_row18_non_finite_options_unknown_split_folder_and_nan_corners(
    run: Path, split: Path, tmp_path: Path
) -> None:
    one_line_error(
        lbds("sync", run, "--out", tmp_path / "s.json", "--exposure-start-offset", "nan"),
        "--exposure-start-offset",
    )
    rig = tmp_path / "rig.yaml"
    rig.write_text("devices:\n  fog: {backend: fog_vg941, port: /dev/null}\n")
    for duration in ("nan", "inf", "0", "-3"):
        one_line_error(lbds("record", "--rig", rig, "--out", tmp_path / "r.mcap",
                            "--duration", duration), "--duration")  # fmt: skip
    one_line_error(
        lbds("export", run, "--split", "Bo/gus", "--out", tmp_path / "b.h5"), "--split 'Bo/gus'"
    )
    one_line_error(lbds("validate", tmp_path), "is a folder")
    nan = _broken_split(split, tmp_path / "Nan.h5", "nan corners")
    result = lbds("validate", nan)
    assert result.returncode == 1 and "corners/points" in result.stderr
    assert "NaN" in result.stderr
