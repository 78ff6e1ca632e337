"""Two installs from the lock give the same recording for the same seed (issue 21's check).

    .venv/bin/python bench/same_seed_same_bytes.py [--installs 2] [--keep DIR]

Clones this repository (its committed HEAD) ``--installs`` times into a temporary folder, runs
``./setup.sh`` in each (a fresh ``.venv`` from ``requirements.txt``), and in each simulates
``lbds simulate sensorhex-48 --seed 4 --duration 2 --scene pebble``. Prints each install's time,
whether the installed packages (``pip freeze``) are the same, and whether the recordings are the
same: message by message (topic, log and publish time, data), in their metadata, and byte for
byte. Minutes of work: each install builds PyGObject.
"""

import argparse
import hashlib
import subprocess
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
SIMULATE = ["simulate", "sensorhex-48", "--seed", "4", "--duration", "2", "--scene", "pebble"]


def messages_digest(path: Path) -> tuple[str, int, dict[str, dict[str, str]]]:
    """sha256 over every message's topic, times and data; the message count; the metadata."""
    digest, count, metadata = hashlib.sha256(), 0, {}
    with path.open("rb") as stream:
        reader = make_reader(stream)
        for _, channel, message in reader.iter_messages(log_time_order=True):
            digest.update(channel.topic.encode())
            digest.update(message.log_time.to_bytes(8, "little"))
            digest.update(message.publish_time.to_bytes(8, "little"))
            digest.update(message.data)
            count += 1
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
    return digest.hexdigest(), count, metadata


def same(values: list[object]) -> bool:
    return all(value == values[0] for value in values)


def install_and_simulate(folder: Path) -> tuple[float, str, Path]:
    """Clone, set up, simulate: (setup seconds, pip freeze, the recording)."""
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(folder)], check=True)
    start = time.perf_counter()
    subprocess.run(["./setup.sh"], cwd=folder, check=True, stdout=subprocess.DEVNULL)
    setup_s = time.perf_counter() - start
    freeze = subprocess.run(
        [str(folder / ".venv/bin/python"), "-m", "pip", "freeze", "--exclude-editable"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    out = folder.parent / f"{folder.name}.mcap"
    subprocess.run(
        [str(folder / ".venv/bin/lbds"), *SIMULATE, "--out", str(out)],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    return setup_s, freeze, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--installs", type=int, default=2)
    parser.add_argument("--keep", type=Path, help="keep the clones and recordings here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        base = args.keep or Path(scratch)
        base.mkdir(parents=True, exist_ok=True)
        runs = [install_and_simulate(base / f"install{k}") for k in range(args.installs)]
        digests = [messages_digest(out) for _, _, out in runs]
        for k, (run, (digest, count, _)) in enumerate(zip(runs, digests, strict=True)):
            setup_s, _, out = run
            print(f"install {k}: setup {setup_s:6.1f} s, {out.stat().st_size} bytes, "
                  f"{count} messages, messages sha256 {digest[:16]}")  # fmt: skip
        print(f"installed packages the same: {same([freeze for _, freeze, _ in runs])}")
        print(f"messages the same: {same([d[:2] for d in digests])}")
        print(f"metadata the same: {same([d[2] for d in digests])}")
        print(f"files byte-identical: {same([out.read_bytes() for _, _, out in runs])}")


if __name__ == "__main__":
    main()
