"""Issue 23, rows B and C: Ctrl-C (SIGINT) and SIGTERM end every long command with one line,
exit status 130 or 143, the inputs unchanged and no temporary file left.

Real ``lbds`` processes get real signals. Each is sent at a moment the test has seen, not after a
guessed delay, so a loaded machine changes nothing: the process is stopped (SIGSTOP) once it is
where the case wants it (its signal handlers installed: start-up; a ``.partial`` file beside the
output: writing it; its input open and some CPU time spent: working), the test checks that it is
still there, and only then gets the signal and is continued.
"""

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

LBDS = str(Path(sys.executable).with_name("lbds"))
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}
NOTHING_WRITTEN = "lbds: interrupted; nothing written"


def checksums(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.partial"))


def handlers_installed(pid: int) -> bool:
    """lbds catches SIGTERM (Python alone does not): its start-up has begun."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next(line for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(caught.split()[1], 16) & (1 << (signal.SIGTERM - 1)))


def cpu_seconds(pid: int) -> float:
    """User + system CPU time the process has used."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def writing(folder: Path) -> Callable[[int], bool]:
    """The process has a temporary output file in ``folder``."""
    return lambda _pid: bool(partials(folder))


def working(seconds: float) -> Callable[[int], bool]:
    return lambda pid: handlers_installed(pid) and cpu_seconds(pid) >= seconds


def has_opened(path: Path) -> Callable[[int], bool]:
    """The process has had ``path`` open (its command is under way; true from then on)."""
    target = os.path.realpath(path)
    seen = False

    def check(pid: int) -> bool:
        nonlocal seen
        try:
            links = [f"/proc/{pid}/fd/{fd}" for fd in os.listdir(f"/proc/{pid}/fd")]
        except OSError:
            return seen
        for link in links:
            try:
                seen = seen or os.readlink(link) == target
            except OSError:
                continue
        return seen

    return check


def interrupted(
    args: list[str | Path], signum: int, ready: Callable[[int], bool], logs: Path
) -> tuple[int, str]:
    """Run ``lbds ARGS`` in a process group of its own, send ``signum`` once ``ready(pid)``; its
    exit status and stderr once every process of the group has ended.

    SIGINT goes to the whole group, as a terminal's Ctrl-C does (a command's worker processes
    get it too); SIGTERM to lbds alone, as ``kill PID`` does.
    """
    logs.mkdir(exist_ok=True)
    with (logs / "stdout").open("w") as out, (logs / "stderr").open("w+") as err:
        process = subprocess.Popen(
            [LBDS, *map(str, args)], stdout=out, stderr=err, start_new_session=True
        )
        group = process.pid
        try:
            deadline = time.monotonic() + 300
            while not ready(process.pid) and process.poll() is None:
                assert time.monotonic() < deadline, "never got where the signal is to be sent"
                time.sleep(0.002)
            os.killpg(group, signal.SIGSTOP)
            assert process.poll() is None, f"{args[0]} ended before the signal"
            assert ready(process.pid), "no longer where the signal was to be sent"
            if signum == signal.SIGINT:
                os.killpg(group, signum)
            else:
                os.kill(process.pid, signum)
            os.killpg(group, signal.SIGCONT)
            code = process.wait(timeout=120)
            _wait_for_group(group, seconds=60)  # a worker's late words would be on stderr too
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(group, signal.SIGKILL)
            process.wait()
        err.seek(0)
        return code, err.read()


def _wait_for_group(group: int, *, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"processes of the command are still running {seconds} s after it")


def assert_one_line(code: int, stderr: str, signum: int, line: str = NOTHING_WRITTEN) -> None:
    assert code == EXIT[signum], (code, stderr[-2000:])
    assert stderr.splitlines() == [line], stderr[-2000:]


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ROS 2 sqlite3 bag of 200 noisy 640×480 frames (60 MB; an import of a second or so)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path_factory.mktemp("signals") / "bag"
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    rng = np.random.default_rng(5)
    with Writer(path, version=9) as writer:
        connection = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=store)
        for k in range(200):
            ns = 1_000_000_000 + k * 50_000_000
            stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            image = types["sensor_msgs/msg/Image"](
                header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="x"), height=480,
                width=640, encoding="mono8", is_bigendian=0, step=640,
                data=rng.integers(0, 256, 480 * 640, dtype=np.uint8),
            )  # fmt: skip
            writer.write(connection, ns, store.serialize_cdr(image, "sensor_msgs/msg/Image"))
    return path


@pytest.fixture(scope="module")
def imported(bag: Path) -> Path:
    """The bag imported (60 MB of incompressible frames: a recovery of a second or so)."""
    out = bag.with_name("imported.mcap")
    done = subprocess.run(
        [LBDS, "import", str(bag), "--out", str(out), "--exposure", "0.01"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_rowB_a_signal_during_start_up_is_one_line(bag: Path, tmp_path: Path, signum: int) -> None:
    before = checksums(bag)
    out = tmp_path / "out.mcap"
    code, stderr = interrupted(
        ["import", bag, "--out", out, "--exposure", "0.01"], signum, handlers_installed,
        tmp_path / "logs",
    )  # fmt: skip
    assert_one_line(code, stderr, signum)
    assert "Traceback" not in stderr
    assert not out.exists() and partials(tmp_path) == [] and checksums(bag) == before


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_rowsB_C_import_interrupted_while_writing(bag: Path, tmp_path: Path, signum: int) -> None:
    before = checksums(bag)
    folder = tmp_path / "out"
    folder.mkdir()
    out = folder / "out.mcap"
    code, stderr = interrupted(
        ["import", bag, "--out", out, "--exposure", "0.01"], signum, writing(folder),
        tmp_path / "logs",
    )  # fmt: skip
    assert_one_line(code, stderr, signum)
    assert sorted(folder.iterdir()) == [] and checksums(bag) == before


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_rowsB_C_recover_interrupted_while_writing(
    imported: Path, tmp_path: Path, signum: int
) -> None:
    before = hashlib.sha256(imported.read_bytes()).hexdigest()
    out = tmp_path / "fixed.mcap"
    code, stderr = interrupted(
        ["recover", imported, "--out", out], signum, writing(tmp_path), tmp_path / "logs"
    )
    assert_one_line(code, stderr, signum)
    assert not out.exists() and partials(tmp_path) == []
    assert hashlib.sha256(imported.read_bytes()).hexdigest() == before


@pytest.mark.parametrize(
    ("command", "signum"), [("sync", signal.SIGINT), ("export", signal.SIGINT)]
)
def test_rowB_sync_and_export_interrupted_while_working(
    robot_run: Any, tmp_path: Path, command: str, signum: int
) -> None:
    recording = tmp_path / "run.mcap"
    recording.symlink_to(robot_run.recording)
    before = hashlib.sha256(robot_run.recording.read_bytes()).hexdigest()
    args: list[str | Path] = (
        ["sync", recording, "--out", tmp_path / "run.sync.json"] if command == "sync"
        else ["export", recording, "--split", "SensoRHex", "--out", tmp_path / "run.h5"]
    )  # fmt: skip
    code, stderr = interrupted(args, signum, has_opened(recording), tmp_path / "logs")
    assert_one_line(code, stderr, signum)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs", "run.mcap"]
    assert hashlib.sha256(robot_run.recording.read_bytes()).hexdigest() == before


def test_rowB_build_benchmark_says_what_it_keeps(tmp_path: Path) -> None:
    out = tmp_path / "splits"
    simulating = working(0.5)  # once OUT/recordings/ is made, the command has said what it keeps
    code, stderr = interrupted(
        ["build-benchmark", "--out", out, "--splits", "Sp02"], signal.SIGINT,
        lambda pid: (out / "recordings").is_dir() and simulating(pid), tmp_path / "logs",
    )  # fmt: skip
    kept = f"the splits finished so far are kept in {out}/; run it again to resume"
    assert_one_line(code, stderr, signal.SIGINT, f"lbds: interrupted; {kept}")
    assert partials(tmp_path) == []


def test_rowsC_D_recover_of_a_manifest_interrupted_keeps_the_existing_set(tmp_path: Path) -> None:
    """SIGTERM while the parts are recovered: no temporary part is left, and an existing set of
    the output's name (being replaced with --overwrite) is as it was."""
    from lbds.schemas.recording.parts_writer import PartsWriter
    from lbds.schemas.topics import CAMERA_IMAGE

    rng = np.random.default_rng(8)  # 60 MB of incompressible messages in four parts
    with PartsWriter(tmp_path / "run.mcap", split_bytes=15_000_000) as writer:
        for k in range(200):
            writer.rotate_if_due(elapsed_ns=0)
            writer.write_cdr(CAMERA_IMAGE, rng.bytes(300_000), log_time_ns=10**18 + k * 10**7)
    assert len(writer.parts) == 4
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "mine.parts.json").write_text("{}")
    (mine / "mine_0000.mcap").write_bytes(b"the user's part")
    before = checksums(tmp_path)
    code, stderr = interrupted(
        ["recover", writer.path, "--out", mine / "mine.parts.json", "--overwrite"],
        signal.SIGTERM, writing(mine), tmp_path / "logs",
    )  # fmt: skip
    assert_one_line(code, stderr, signal.SIGTERM)
    assert {k: v for k, v in checksums(tmp_path).items() if not k.startswith("logs/")} == before
