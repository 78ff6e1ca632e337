"""The ``lbds`` command line, run as users run it (a subprocess of the installed script)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

# the script installed beside this interpreter (the venv need not be activated)
LBDS = str(Path(sys.executable).with_name("lbds"))


def lbds(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_version_and_help_on_every_command() -> None:
    assert lbds("--version").stdout.startswith("lbds ")
    commands = ("simulate", "info", "demo", "emulate", "record", "recover", "sync", "export")
    for command in (*commands, "build-benchmark", "validate", "bench", "view"):
        result = lbds(command, "--help")
        assert result.returncode == 0 and "Usage" in result.stdout, command


def test_export_errors_are_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "run.mcap"
    result = lbds("export", str(missing), "--split", "Sp05", "--out", str(tmp_path / "x.h5"))
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.strip().splitlines() == [f"lbds: error: {missing}: no such recording"]
    result = lbds("export", str(missing), "--split", "Sp05", "--out", "x.h5", "--grid", "5by7")
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "lbds: error: --grid '5by7': give rows x columns, e.g. 5x7"
    ]
    assert not (tmp_path / "x.h5").exists()


def test_sync_on_a_missing_recording_fails_with_one_line(tmp_path: Path) -> None:
    recording = tmp_path / "run:x:1.mcap"  # printed as it is, not as an emoji code
    result = lbds("sync", str(recording), "--out", str(tmp_path / "x.json"))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"lbds: error: {recording}: cannot open (No such file or directory)"
    ]


def test_info_on_bad_files_fails_with_one_line(robot_run, tmp_path: Path) -> None:
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(robot_run.recording.read_bytes()[:300_000])
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    for path, expected in ((truncated, "truncated"), (text, "not an MCAP file")):
        result = lbds("info", str(path))
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 1 and len(lines) == 1, result.stderr
        assert lines[0].startswith(f"lbds: error: {path}") and expected in lines[0]


def test_info_json_lists_topics_rates_and_metadata(robot_run) -> None:
    result = lbds("info", str(robot_run.recording), "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    rates = {t["topic"]: t["rate_hz"] for t in info["topics"]}
    assert abs(rates["/fog"] - 600) < 6 and abs(rates["/camera/image_raw"] - 14.98) < 0.15
    assert info["metadata"]["lbds.run"]["scenario"] == "sensorhex-08"
    assert info["metadata"]["lbds.calibration"]["image_size"] == [1280, 960]


def test_bad_options_name_the_option() -> None:
    result = lbds("simulate", "sensorhex-99", "--out", "x.mcap")
    assert result.returncode == 1 and "unknown scenario 'sensorhex-99'" in result.stderr
    result = lbds("simulate", "Sp05", "--out", "x.mcap", "--duration", "5")
    assert result.returncode == 1 and "--duration applies to sensorhex" in result.stderr
    result = lbds("simulate", "Sp05", "--out", "x.mcap", "--scene", "moon")
    assert result.returncode == 1 and "unknown scene 'moon'" in result.stderr


def test_sensorhex_48_acceptance(tmp_path: Path) -> None:
    """The issue's check: the full 17 s run, read by rosbags, every stream at its true rate."""
    out = tmp_path / "r.mcap"
    result = lbds("simulate", "sensorhex-48", "--out", str(out), "--seed", "1")
    assert result.returncode == 0, result.stderr
    truth = json.loads(out.with_name("r.truth.json").read_text())
    assert set(truth["clocks"]) == {"camera", "fog", "imu", "mocap"}
    assert all({"offset_s", "rate"} <= set(c) for c in truth["clocks"].values())
    times: dict[str, list[int]] = {}
    with AnyReader([out]) as reader:
        for connection, log_time, _ in reader.messages():
            times.setdefault(connection.topic, []).append(log_time)
    mocap = truth["mocap"]
    expected = {
        "/camera/image_raw": truth["camera"]["true_frame_rate_hz"],
        "/fog": 600.0,
        "/imu/raw": 1 / 0.003,
        "/mocap/frame": 120.0 * (1 - mocap["frames_dropped"] / mocap["frames_sent"]),
    }
    for topic, rate in expected.items():
        t = np.asarray(times[topic])
        measured = (t.size - 1) / ((t[-1] - t[0]) / 1e9)
        assert abs(measured / rate - 1) < 0.01, (topic, measured, rate)


def test_sync_writes_the_clock_maps_and_the_plot(robot_run, tmp_path: Path) -> None:
    out, plot = tmp_path / "run.sync.json", tmp_path / "sync.png"
    result = lbds("sync", str(robot_run.recording), "--out", str(out), "--plot", str(plot))
    assert result.returncode == 0, result.stderr
    document = json.loads(out.read_text())
    assert set(document["clocks"]) == set(robot_run.truth["clocks"])
    assert all({"offset_s", "rate"} <= set(c) for c in document["clocks"].values())
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sync_of_a_rail_run_prints_its_trigger_matches(rail_run, tmp_path: Path) -> None:
    # a rail sync matches the cart's triggers to frames and has no image pairs to report
    out = tmp_path / "rail.sync.json"
    result = lbds("sync", str(rail_run.recording), "--out", str(out))
    assert result.returncode == 0, result.stderr
    frames = json.loads(out.read_text())["quality"]["frames"]
    assert f"frames: {frames['matched']} matched, {frames['left_out']} left out" in result.stdout
    assert "pairs" not in result.stdout
