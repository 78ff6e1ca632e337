"""Issue 14 item 3's acceptance: a 3-minute session recorded in 60 s parts reads as one recording.

    .venv/bin/python bench/recording_parts.py [--scenario sensorhex-22] [--duration 180]
        [--split-duration 60] [--seed 0] [--keep DIR]

``lbds emulate SCENARIO --duration D`` serves the virtual SensoRHex on its real transports (ptys,
NatNet on 127.0.0.1, the camera over TCP) and ``lbds record --split-duration S --duration D``
records it, each in a process of its own; then ``lbds info``, ``lbds sync`` and ``lbds export``
take the manifest ``run.parts.json`` as the recording, and ``lbds validate`` checks the split.

Checked, and printed one line each: the number of parts and that each opens alone; every message
the emulators sent is in exactly one part (per device: sent, recorded, recorded twice); at every
seam the FOG's sample counter goes on by one and the camera's frame ids by one (or by the frames
the camera itself dropped); every frame has its image and its frame info in the same part; every
recorded frame is exported, each exposure as many frame periods after the last as its frame id
is after the last one's. Then PASS or FAIL.

Run it alone: the emulated camera renders 15 frames a second in real time on the machine's cores.
About 7 minutes on two cores (3 of recording, then sync and export of 2700 frames).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from lbds.schemas.recording.reader import Recording

LBDS = str(Path(sys.executable).with_name("lbds"))
ENV = {**os.environ, "COLUMNS": "400"}  # rich's lines unwrapped, so the counts line parses


def run_lbds(*args: str) -> str:
    started = time.monotonic()
    done = subprocess.run([LBDS, *args], capture_output=True, text=True, env=ENV)
    if done.returncode != 0:
        raise SystemExit(f"lbds {args[0]} failed: {done.stderr.strip()[-1500:]}")
    print(f"lbds {args[0]}: {time.monotonic() - started:.0f} s", flush=True)
    return done.stdout


def record(folder: Path, *, scenario: str, duration: float, split: float, seed: int) -> dict:
    """Emulate and record; the emulators' counts."""
    rig = folder / "rig.yaml"
    emulate = subprocess.Popen(
        [
            LBDS,
            "emulate",
            scenario,
            "--rig-out",
            str(rig),
            "--duration",
            f"{duration:g}",
            "--seed",
            str(seed),
            "--natnet-port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    started = time.monotonic()
    try:
        done = subprocess.run(
            [
                LBDS,
                "record",
                "--rig",
                str(rig),
                "--out",
                str(folder / "run.mcap"),
                "--split-duration",
                f"{split:g}",
                "--duration",
                f"{duration:g}",
            ],
            capture_output=True,
            text=True,
            env=ENV,
        )
    finally:
        emulate.send_signal(2)
        stdout, stderr = emulate.communicate(timeout=60)
    if done.returncode != 0:
        raise SystemExit(f"lbds record failed: {done.stderr.strip()[-2000:]}")
    print(f"lbds record: {time.monotonic() - started:.0f} s; {done.stdout.strip()}", flush=True)
    line = next((x for x in stdout.splitlines() if x.startswith("emulators stopped: ")), None)
    if line is None:
        raise SystemExit(f"lbds emulate said no counts: {stdout[-500:]} {stderr[-1500:]}")
    return dict(json.loads(line.removeprefix("emulators stopped: ")))


def seams(manifest: Path, counts: dict[str, Any]) -> tuple[list[str], bool, list[int]]:
    """The checks of the parts and their seams: lines, whether all hold, and the camera's frame
    ids in recording order."""
    lines: list[str] = []
    camera_ids: list[int] = []
    ok = True
    document = json.loads(manifest.read_text())
    files = [manifest.with_name(p["file"]) for p in document["parts"]]
    per_part: list[dict[str, list[tuple[int, int]]]] = []
    for file in files:
        with Recording(file) as part:  # each part is a recording of its own
            stamps: dict[str, list[tuple[int, int]]] = {}
            for item in part.stamps(
                ["/fog", "/imu/raw", "/mocap/frame", "/camera/image_raw", "/camera/frame_info"]
            ):
                stamps.setdefault(item.topic, []).append((item.log_time_ns, item.sequence))
            per_part.append(stamps)
            span = (part.end_ns - part.start_ns) / 1e9
            lines.append(
                f"{file.name}: opens alone, {span:.1f} s, "
                f"{sum(t.message_count for t in part.topics.values())} messages"
            )
    for topic, device in (
        ("/fog", "fog"),
        ("/imu/raw", "imu"),
        ("/mocap/frame", "mocap"),
        ("/camera/image_raw", "camera"),
    ):
        found = [m for stamps in per_part for m in stamps.get(topic, [])]
        twice = len(found) - len(set(found)) if topic != "/imu/raw" else 0  # GX1 stamps repeat
        sent = counts[device]["sent"]
        good = len(found) == sent and twice == 0
        ok &= good
        lines.append(
            f"{topic}: sent {sent}, recorded {len(found)}, twice {twice}"
            f" {'ok' if good else 'LOST OR DUPLICATED'}"
        )
    for topic, modulo in (("/fog", 1 << 16), ("/camera/image_raw", 1 << 32)):
        merged = sorted(  # by log time only: one read's samples share it, keep their order
            ((t, seq, k) for k, stamps in enumerate(per_part) for t, seq in stamps[topic]),
            key=lambda item: item[0],
        )
        step = np.diff([sequence for _, sequence, _ in merged]) % modulo
        seam_at = [i for i in range(len(merged) - 1) if merged[i][2] != merged[i + 1][2]]
        at_seams = ", ".join(
            f"{merged[i][1]} → {merged[i + 1][1]} (part {merged[i][2]}|{merged[i + 1][2]})"
            for i in seam_at
        )
        if topic == "/fog":  # the FOG's 16-bit sample counter: +1 from sample to sample
            good = bool(np.all(step == 1))
            what = f"every step +1 (mod 2^16): {'yes' if good else 'NO'}"
        else:  # the camera's frame ids: every frame sent is recorded (counted above), in order
            good = bool(np.all(step >= 1))
            what = f"rising: {'yes' if good else 'NO'}, largest step {int(step.max())}"
            camera_ids = [sequence for _, sequence, _ in merged]
        ok &= good
        lines.append(f"{topic} across the seams: {at_seams}; {what}")
    split_frames = all(
        {s for _, s in p["/camera/image_raw"]} == {s for _, s in p["/camera/frame_info"]}
        for p in per_part
    )
    ok &= split_frames
    lines.append(f"every frame's image and info in one part: {'yes' if split_frames else 'NO'}")
    return lines, ok, camera_ids


def export_seams(split: Path, frame_rate: float, camera_ids: list[int]) -> tuple[str, bool]:
    """Every recorded frame exported, spaced as the camera's frame ids say (a frame the emulated
    camera itself did not deliver is a gap of its id and of its exposure alike, not a seam's)."""
    with h5py.File(split, "r") as h5:
        (sequence,) = h5["sequences"].values()
        starts = np.asarray(sequence["frames/t_exposure"])[:, 0]
    periods = np.rint(np.diff(starts) * frame_rate).astype(int)
    id_steps = np.diff(camera_ids)
    good = starts.size == len(camera_ids) and bool(np.array_equal(periods, id_steps))
    skipped = int(np.sum(id_steps - 1)) if id_steps.size else 0
    return (
        f"export: {starts.size} frames of {len(camera_ids)} recorded, each exposure "
        f"{'as far from the last as its frame id' if good else 'NOT where its frame id says'} "
        f"(the camera skipped {skipped} ids itself) {'ok' if good else 'GAP'}",
        good,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="sensorhex-22")
    parser.add_argument("--duration", type=float, default=180.0)
    parser.add_argument("--split-duration", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, help="Keep the files in this folder.")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="lbds-split-")) if args.keep is None else args.keep
    folder.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    try:
        counts = record(
            folder,
            scenario=args.scenario,
            duration=args.duration,
            split=args.split_duration,
            seed=args.seed,
        )
        manifest = folder / "run.parts.json"
        parts = sorted(folder.glob("run_*.mcap"))
        expected = int(np.ceil(args.duration / args.split_duration))
        print(
            f"{args.scenario}, {args.duration:g} s, --split-duration {args.split_duration:g}: "
            f"{len(parts)} parts ({', '.join(p.name for p in parts)}) + {manifest.name}"
        )
        ok = len(parts) == expected
        lines, seams_ok, camera_ids = seams(manifest, counts)
        ok &= seams_ok
        for line in lines:
            print(line)
        info = json.loads(run_lbds("info", str(manifest), "--json"))
        print(
            f"lbds info: {info['messages']} messages, {info['duration_s']:.1f} s, "
            f"{len(info['parts'])} parts"
        )
        run_lbds("sync", str(manifest), "--out", str(folder / "run.sync.json"))
        sync = json.loads((folder / "run.sync.json").read_text())
        run_lbds(
            "export", str(manifest), "--split", "SensoRHex", "--out", str(folder / "SensoRHex.h5")
        )
        run_lbds("validate", str(folder / "SensoRHex.h5"))
        rate = float(sync["camera"].get("frame_rate_hz") or 15.0)
        line, good = export_seams(folder / "SensoRHex.h5", rate, camera_ids)
        print(line)
        ok &= good
        print(
            f"{'PASS' if ok else 'FAIL'}: {len(parts)} parts of {args.split_duration:g} s read "
            f"as one recording by lbds info, sync and export; nothing lost at the seams "
            f"({time.monotonic() - began:.0f} s in all)"
        )
    finally:
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    if not ok:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
