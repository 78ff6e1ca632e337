"""``lbds demo``: the whole chain on the virtual rig, each step the command a user would run."""

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.schemas.outputs import create_folder, write_text
from lbds.schemas.recording.reader import Recording, describe
from lbds.tools.cli.app import app, console, keep_on_interrupt
from lbds.tools.cli.consumers import bench_command
from lbds.tools.cli.dataset import export_command, sync_command, validate_command
from lbds.tools.cli.options import (
    seed_in_range,
)
from lbds.tools.cli.recording import info_table, record_with_live_view


@app.command("demo")
def demo_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for every output.")] = Path(
        "demo-out"
    ),
    seed: Annotated[int, typer.Option(help="Random seed (0 … 2³²−1).", callback=seed_in_range)] = 0,
    view: Annotated[
        bool, typer.Option("--view", help="Then open the viewer on the demo's recording.")
    ] = False,
) -> None:
    """Run the whole chain on the virtual rig (emulate → record → sync → export → bench)."""
    import threading

    from lbds.acquire.emulate import start_emulation
    from lbds.acquire.recorder import Recorder
    from lbds.acquire.rig import save_rig
    from lbds.tools.plots import contact_sheet, motion_plot

    create_folder(out, label="--out")
    keep_on_interrupt(f"the steps finished so far are kept in {out}/")
    recording_path = out / "sensorhex-22.mcap"
    sync_path = out / "sensorhex-22.sync.json"
    split_path = out / "SensoRHex.h5"
    console.print("1/7 lbds emulate: 8 s of SensoRHex at 22 cm/s on ptys, NatNet and TCP")
    emulation = start_emulation(
        scenario("sensorhex-22", duration_s=8.0), seed=seed, natnet_ports=(0, 0)
    )
    try:
        save_rig(emulation.rig, out / "rig.yaml")
        console.print(f"2/7 lbds record --rig {out / 'rig.yaml'} --out {recording_path}")
        recorder = Recorder(  # a rerun of the demo replaces its recording
            emulation.rig, recording_path, duration_s=30.0, overwrite=True
        )

        def stop_after_the_run() -> None:
            while not emulation.finished:
                time.sleep(0.2)
            time.sleep(0.5)
            recorder.stop()

        threading.Thread(target=stop_after_the_run, daemon=True).start()
        record_with_live_view(recorder, recording_path)
    finally:
        emulation.stop()
    console.print(f"   emulators sent: {json.dumps(emulation.counts())}")
    console.print("3/7 lbds info")
    with Recording(recording_path) as recording:
        info = describe(recording)
        write_text(out / "info.json", json.dumps(info, indent=1))
        info_table(info)
        console.print("4/7 contact sheet and motion plot")
        sheet = contact_sheet(recording, out / "contact_sheet.png")
        plot = motion_plot(recording, out / "motion.png")
    console.print(f"5/7 lbds sync {recording_path} --out {sync_path} --plot {out / 'sync.png'}")
    sync_command(recording_path, sync_path, plot=out / "sync.png")
    console.print(f"6/7 lbds export {recording_path} --split SensoRHex --out {split_path}")
    export_command([recording_path], split="SensoRHex", out=split_path)
    validate_command(split_path)
    report = out / "report"
    console.print(
        f"7/7 lbds bench {split_path} --methods none,wiener,mid --detectors harris,fast "
        f"--frames 6 --out {report}"
    )
    bench_command(
        [split_path], report, methods="none,wiener,mid", detectors="harris,fast", frames=6
    )
    console.print(
        f"demo outputs in {out}/: rig.yaml, {recording_path.name}, info.json, {sheet.name}, "
        f"{plot.name}, {sync_path.name}, sync.png; the split: {split_path}; "
        f"the bench report: {report / 'index.html'}"
    )
    if view:
        from lbds.tools.viewer import serve

        serve(recording_path, port=0, open_browser=True, announce=console.print)
