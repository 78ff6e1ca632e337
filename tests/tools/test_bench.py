"""``lbds bench`` on small synthetic splits written with SplitWriter (the writer export uses)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.dataset.psf import linear_psf
from lbds.dataset.split import open_split
from lbds.dataset.split_writer import SplitWriter
from lbds.schemas.errors import ConfigError, SplitError
from lbds.tools import restoration
from lbds.tools.benchmark import run_bench
from lbds.tools.restoration import registration

H, W, SQUARE = 96, 128, 12
K = np.array([[100.0, 0.0, 64.0], [0.0, 100.0, 48.0], [0.0, 0.0, 1.0]])
SINGLE = ("none", "wiener", "rl", "krishnan")
LBDS = str(Path(sys.executable).with_name("lbds"))


def checkerboard(ox: float, oy: float, ss: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A [0.15, 0.85] checkerboard (lens blur sigma 0.8 px) and its interior corners (x, y)."""
    yy, xx = np.mgrid[0 : H * ss, 0 : W * ss]
    x = (xx + 0.5) / ss - 0.5 - ox
    y = (yy + 0.5) / ss - 0.5 - oy
    v = ((np.floor(x / SQUARE) + np.floor(y / SQUARE)) % 2).reshape(H, ss, W, ss).mean(axis=(1, 3))
    v = cv2.GaussianBlur(v, (0, 0), 0.8)
    cx, cy = np.meshgrid(
        ox + SQUARE * np.arange(-1, W // SQUARE + 2), oy + SQUARE * np.arange(-1, 10)
    )
    pts = np.column_stack([cx.ravel(), cy.ravel()])
    inside = (pts[:, 0] > 2) & (pts[:, 0] < W - 3) & (pts[:, 1] > 2) & (pts[:, 1] < H - 3)
    return 0.15 + 0.7 * v, pts[inside]


def write_split(
    path: Path, blur_px: float, *, frames: int = 3, seed: int = 0, rail: bool = True,
    gyro_blur: bool = False,
) -> None:  # fmt: skip
    """A split of one checkerboard sequence blurred horizontally by ``blur_px`` (+ noise 2/255).

    Its IMU reads no rotation, or with ``gyro_blur`` the turn about the camera's y axis that
    blurs by ``blur_px`` over the 50 ms exposure (f = 100 px: ``blur_px / (f · 0.05)`` rad/s).
    """
    rng = np.random.default_rng(seed)
    psf = linear_psf(blur_px, 0.0)
    sharp, blurred, corners, offsets = [], [], [], [0]
    for k in range(frames):
        image, pts = checkerboard(2.3 + 1.7 * k, 3.1 + 0.6 * k)
        noisy = restoration.blur(image, psf) * 255 + rng.normal(0, 2.0, image.shape)
        sharp.append(np.rint(image * 255).astype(np.uint8))
        blurred.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
        corners.append(pts)
        offsets.append(offsets[-1] + len(pts))
    t = np.column_stack([np.arange(frames) * 0.1, np.arange(frames) * 0.1 + 0.05])
    gyro_t = np.linspace(-0.1, frames * 0.1 + 0.1, 200)
    rates = np.zeros((200, 3))
    if gyro_blur:
        rates[:, 1] = blur_px / (K[0, 0] * 0.05)
    with SplitWriter(path, split=path.stem, source="simulated") as writer:
        writer.write_calibration(
            camera_matrix=K,
            distortion=np.zeros(5),
            image_size=(W, H),
            R_camera_fog=np.eye(3),
            R_camera_imu=np.eye(3),
            R_camera_body=np.eye(3),
        )
        writer.add_sequence(
            f"{path.stem}-000",
            attrs={
                "scene": "checkerboard",
                "speed": blur_px / 100,
                "exposure": 0.05,
                "frame_rate": 10.0,
                "source_recording": "synthetic.mcap",
                "source_checksum": "0" * 64,
            },
            blurred=np.stack(blurred),
            sharp=np.stack(sharp),
            t_exposure=t,
            blur_px=np.full(frames, float(blur_px)),
            blur_estimate_px=np.full(frames, np.nan),
            kernels=np.broadcast_to(psf, (frames, 1, 1, *psf.shape)).astype(np.float32),
            centers=[[[W / 2, H / 2]]],
            corners_points=np.concatenate(corners),
            corners_offsets=np.array(offsets),
            motion={"imu": {"t": gyro_t, "angular_velocity_rad_s": rates}},
            trigger_index=np.arange(frames) if rail else None,
        )


@pytest.fixture(scope="module")
def rail(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sp02/Sp03/Sp05/Sp06 at 6, 9, 15 and 18 px of blur."""
    folder = tmp_path_factory.mktemp("rail")
    for name, blur_px, seed in (("Sp02", 6, 0), ("Sp03", 9, 1), ("Sp05", 15, 2), ("Sp06", 18, 3)):
        write_split(folder / f"{name}.h5", blur_px, seed=seed)
    return folder


def test_local_cluster_writes_the_report_and_no_db_falls_with_blur(rail: Path, tmp_path: Path):
    out = tmp_path / "rep"
    done: list[tuple[int, int]] = []
    run = run_bench(
        [rail / "Sp02.h5", rail / "Sp05.h5"],
        methods=["none", "wiener", "rl", "krishnan", "mid"],
        detectors=["harris", "fast"],
        out=out,
        workers=2,
        progress=lambda d, t: done.append((d, t)),
    )
    assert run.units == run.computed == 10 and done[-1] == (10, 10)
    document = json.loads((out / "results.json").read_text())
    assert document["run"]["scheduler"] == "local" and document["run"]["workers"] == 2
    assert list(document["splits"]) == ["Sp02", "Sp05"]
    for split in document["splits"].values():
        assert split["frames"] == 3
        for detector in ("harris", "fast"):
            for method in ("none", "wiener", "rl", "krishnan", "mid"):
                cell = split["detectors"][detector][method]
                assert 0 < cell["fd_aroc"] <= 1 and 0 <= cell["min_dist"] <= 2**0.5
                assert cell["psnr"] > 10 and 0 < cell["ssim"] <= 1 and cell["ncc"] > 0.5
                assert cell["seconds_per_frame"] >= 0 and cell["frames"] == 3
                # the shared thresholds: 99 geometric + -inf (Harris), 254 integers + -inf (FAST)
                steps = 100 if detector == "harris" else 255
                assert len(cell["roc"]["fpr"]) == len(cell["roc"]["tpr"]) == steps
    harris = {
        s: document["splits"][s]["detectors"]["harris"]["none"]["fd_aroc"] for s in ("Sp02", "Sp05")
    }
    assert harris["Sp05"] < harris["Sp02"]
    # deblurring restores the sharp frame better than the blurred input (PSNR)
    cells = document["splits"]["Sp05"]["detectors"]["harris"]
    assert all(cells[m]["psnr"] > cells["none"]["psnr"] + 3 for m in ("wiener", "krishnan", "mid"))

    tables = (out / "tables.md").read_text()
    section = tables.split("## FD-AROC with harris")[1].split("##")[0]
    row = next(line for line in section.splitlines() if line.startswith("| Sp05 |"))
    values = [float(cell.split()[-1]) for cell in row.strip("|").split("|")[2:]]
    assert len(values) == 5 and values == sorted(values, reverse=True)
    for name in ("Sp02_harris", "Sp02_fast", "Sp05_harris", "Sp05_fast"):
        assert (out / "roc" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "index.html").read_text()
    assert "http" not in page.replace("results.json", "")
    images = [part.split("'")[0] for part in page.split("src='")[1:]]
    assert len(images) == 4 + 2 * 7  # ROC plots; blurred, sharp and 5 methods per split
    assert all((out / image).is_file() for image in images)


def test_mid_finds_its_partner_and_beats_single_frame_methods(tmp_path: Path):
    """20 px with its 30 px partner (as the thesis paired them): mid at least the best one."""
    write_split(tmp_path / "Sp02.h5", 20, seed=0)
    write_split(tmp_path / "Sp03.h5", 30, seed=1)
    run = run_bench(
        [tmp_path / "Sp02.h5"],
        methods=[*SINGLE, "mid"],
        detectors=["harris", "fast"],
        out=tmp_path / "rep",
        scheduler="synchronous",
    )
    assert list(run.results["splits"]) == ["Sp02"]  # the partner is read, not benchmarked
    for detector in ("harris", "fast"):
        cells = run.results["splits"]["Sp02"]["detectors"][detector]
        best = max(cells[m]["fd_aroc"] for m in SINGLE)
        assert cells["mid"]["fd_aroc"] >= best, (detector, cells)
    cells = run.results["splits"]["Sp02"]["detectors"]["harris"]
    # mid is multi-frame R-L by default: the partner's frequencies lift it above R-L alone
    # (17.04 against 16.62 dB; the unknown-boundary padding lifted both, R-L more)
    assert cells["mid"]["psnr"] > cells["rl"]["psnr"] + 0.25


def test_rerun_is_cached_and_a_parameter_change_recomputes_only_its_method(
    rail: Path, tmp_path: Path
):
    options: dict[str, Any] = {
        "methods": ["none", "wiener", "rl"],
        "detectors": ["harris"],
        "out": tmp_path / "rep",
        "scheduler": "synchronous",
        "batch": 2,
    }
    first = run_bench([rail / "Sp02.h5"], **options)
    assert (first.units, first.computed) == (6, 6)  # 3 frames in batches of 2, 3 methods
    again = run_bench([rail / "Sp02.h5"], **options)
    assert again.computed == 0 and again.results["splits"] == first.results["splits"]
    changed = run_bench([rail / "Sp02.h5"], params={"wiener": {"nsr": 0.05}}, **options)
    assert changed.computed == 2
    before = first.results["splits"]["Sp02"]["detectors"]["harris"]
    after = changed.results["splits"]["Sp02"]["detectors"]["harris"]
    assert after["rl"] == before["rl"] and after["none"] == before["none"]
    assert after["wiener"]["psnr"] != before["wiener"]["psnr"]
    assert changed.results["run"]["params"]["wiener"] == {"nsr": 0.05}


def test_free_running_partner_is_registered_by_the_gyro_rotation() -> None:
    image, _ = checkerboard(2.3, 3.1)
    yaw_rate = 0.6  # rad/s about the camera y axis: 0.06 rad, 6 px in 0.1 s
    rot = cv2.Rodrigues(np.array([0.0, yaw_rate * 0.1, 0.0]))[0]
    h = K @ rot.T @ np.linalg.inv(K)  # pixel of frame 0 -> pixel of frame 1
    seen_later = cv2.warpPerspective(image, h, (W, H), flags=cv2.INTER_LINEAR)  # at x1 = h x0

    t = np.linspace(-1.0, 1.0, 400)
    rates = np.tile([0.0, yaw_rate, 0.0], (400, 1))
    # frame 0 exposed over [0, 0.02] s, frame 1 over [0.1, 0.12] s: mid-exposures 0.01, 0.11
    back = registration.register_by_rotation(seen_later, t, rates, 0.01, 0.11, K)
    assert back is not None
    core = (slice(20, -20), slice(30, -30))
    assert np.abs(seen_later - image)[core].mean() > 0.1  # half a square apart before
    assert np.abs(back - image)[core].mean() < 0.02


def test_rail_partner_is_registered_by_the_corner_shift() -> None:
    image, corners = checkerboard(2.3, 3.1)
    partner, partner_corners = checkerboard(4.3, 2.6)  # the same view, 2 px right, 0.5 px up
    assert registration.corner_shift(corners, partner_corners) == pytest.approx((2.0, -0.5))
    back = registration.register_by_corners(partner, corners, partner_corners)
    core = (slice(10, -10), slice(10, -10))
    assert np.abs(partner - image)[core].mean() > 0.05
    assert np.abs(back - image)[core].mean() < 0.01
    # no unambiguous partner corners (a shift of half a square): the frame is used as it is
    far, far_corners = checkerboard(2.3 + SQUARE / 2, 3.1)
    assert registration.corner_shift(corners, far_corners) == (0.0, 0.0)
    assert registration.register_by_corners(far, corners, far_corners) is far


def test_the_gyro_is_read_through_the_split_loader(tmp_path: Path) -> None:
    write_split(tmp_path / "robot.h5", 10, rail=False)
    write_split(tmp_path / "Sp02.h5", 10)
    with open_split(tmp_path / "robot.h5") as split:
        seq = split.sequences["robot-000"]
        np.testing.assert_array_equal(seq.trigger_indices, [-1, -1, -1])
        np.testing.assert_array_equal(seq.blur_px, [10.0, 10.0, 10.0])
        shapes = seq.motion_shapes("imu")
        assert shapes == {"angular_velocity_rad_s": (200, 3), "t": (200,)}
        assert registration.rate_field({"imu": shapes}) == ("imu", "angular_velocity_rad_s")
        samples = seq.motion_stream("imu", ["angular_velocity_rad_s"])
        assert sorted(samples) == ["angular_velocity_rad_s", "t"] and samples["t"].shape == (200,)
        with pytest.raises(SplitError, match="no motion stream 'fog'"):
            seq.motion_stream("fog")
    with open_split(tmp_path / "Sp02.h5") as split:
        np.testing.assert_array_equal(split.sequences["Sp02-000"].trigger_indices, [0, 1, 2])
    # the preferred streams first, then the others; rates rotated into camera axes
    shapes_by_stream = {"mocap": {"t": (5,), "rate_rad_s": (5, 3)}, "fog": {"t": (5,)}}
    assert registration.rate_field(shapes_by_stream) == ("mocap", "rate_rad_s")
    assert registration.rate_field({"rail": {"t": (5,), "position_m": (5,)}}) is None
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rates = registration.to_camera_axes("fog", [[1.0, 2.0, 3.0]], {"R_camera_fog": swap})
    np.testing.assert_array_equal(rates, [[2.0, 1.0, 3.0]])
    body = registration.to_camera_axes("mocap", [[1.0, 2.0, 3.0]], {"R_camera_body": swap})
    np.testing.assert_array_equal(body, [[2.0, 1.0, 3.0]])
    # rates that do not cover both instants: no rotation, the caller uses the frame unregistered
    t = np.linspace(0.0, 1.0, 10)
    assert registration.rotation_between(t, np.zeros((10, 3)), 0.5, 1.5) is None
    np.testing.assert_allclose(registration.rotation_between(t, np.zeros((10, 3)), 0.2, 0.7),
                               np.eye(3), atol=1e-12)  # fmt: skip


def test_free_running_split_runs_mid_with_the_next_frame(tmp_path: Path) -> None:
    write_split(tmp_path / "robot.h5", 10, rail=False)
    run = run_bench(
        [tmp_path / "robot.h5"],
        methods=["none", "mid"],
        detectors=["fast"],
        out=tmp_path / "rep",
        scheduler="synchronous",
    )
    cells = run.results["splits"]["robot"]["detectors"]["fast"]
    assert cells["mid"]["frames"] == 3 and cells["mid"]["psnr"] > cells["none"]["psnr"]


def test_errors_name_the_thing_and_what_to_do(rail: Path, tmp_path: Path) -> None:
    split = [rail / "Sp02.h5"]
    out = tmp_path / "rep"
    with pytest.raises(ConfigError, match="unknown method 'blind'; choose from none, wiener"):
        run_bench(split, methods=["blind"], detectors=["harris"], out=out)
    with pytest.raises(ConfigError, match="unknown detector 'surf'; choose from harris"):
        run_bench(split, methods=["none"], detectors=["surf"], out=out)
    with pytest.raises(ConfigError, match="wiener has no parameter 'iterations'"):
        run_bench(split, methods=["wiener"], detectors=["harris"], out=out,
                  params={"wiener": {"iterations": 3}})  # fmt: skip
    with pytest.raises(SplitError, match=r"Sp09\.h5: no such file"):
        run_bench([rail / "Sp09.h5"], methods=["none"], detectors=["harris"], out=out)
    text = tmp_path / "notes.h5"
    text.write_text("not a split\n")
    with pytest.raises(SplitError, match="not a readable HDF5 file"):
        run_bench([text], methods=["none"], detectors=["harris"], out=out)
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(rail / "Sp05.h5", lonely / "Sp05.h5")
    with pytest.raises(SplitError, match=r"Sp06.h5: missing; mid pairs Sp05.h5 with the Sp06"):
        run_bench([lonely / "Sp05.h5"], methods=["mid"], detectors=["harris"], out=out)


def test_cli_prints_one_line_errors_and_runs(rail: Path, tmp_path: Path) -> None:
    bad = subprocess.run(
        [LBDS, "bench", str(rail / "Sp02.h5"), "--out", str(tmp_path), "--methods", "none,blind"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines() == [
        "lbds: error: unknown method 'blind'; choose from none, wiener, rl, krishnan, mid, "
        "gyro-rl, blind-rl, sharp"
    ]
    good = subprocess.run(
        [LBDS, "bench", str(rail / "Sp02.h5"), "--out", str(tmp_path / "rep"), "--methods",
         "none,wiener", "--detectors", "fast", "--scheduler", "synchronous", "--frames", "2",
         "--param", "wiener.nsr=0.02"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert good.returncode == 0, good.stderr
    assert "2 work units (2 computed, 0 cached)" in good.stdout
    document = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert document["run"]["params"]["wiener"] == {"nsr": 0.02}
    assert document["splits"]["Sp02"]["frames"] == 2


# --- methods as plugins (lbds.tools.benchmark.registry) ---------------------------------------

MY_METHOD = """
import numpy as np
from lbds.tools import restoration
from lbds.tools.benchmark import method

@method(track="non-blind", defaults={"nsr": 0.05}, version="2.1", label="Mine")
def deblur(frame, *, nsr):
    return restoration.wiener(frame.image, frame.psf[0, 0], nsr=nsr)

def plain(frame):
    return frame.image
"""

PLUGIN = """
from lbds.tools.benchmark import method

@method(track="blind", version="0.3", label="Plugin")
def deblur(frame):
    return frame.image * 0.5 + 0.25
"""


def _plugin_site(folder: Path) -> Path:
    """A package installed the way pip would: its module and a dist-info with entry points."""
    site = folder / "site"
    (site / "myplug").mkdir(parents=True)
    (site / "myplug" / "__init__.py").write_text(PLUGIN)
    info = site / "myplug-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myplug\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[lbds.methods]\nmy-plugin = myplug:deblur\n")
    return site


def test_methods_from_a_file_and_an_entry_point_are_ranked_beside_the_built_ins(
    rail: Path, tmp_path: Path
) -> None:
    mine = tmp_path / "my_method.py"
    mine.write_text(MY_METHOD)
    env = {**os.environ, "PYTHONPATH": str(_plugin_site(tmp_path))}
    listed = subprocess.run(
        [LBDS, "bench", "--list-methods", "--method", f"{mine}:deblur"],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    for name, track in (("my-plugin", "blind"), ("deblur", "non-blind"), ("gyro-rl", "gyro-aided"),
                        ("blind-rl", "blind"), ("wiener", "non-blind")):  # fmt: skip
        assert any(name in line and track in line for line in listed.stdout.splitlines()), name
    assert "entry point myplug 1.0" in listed.stdout
    out = tmp_path / "rep"
    done = subprocess.run(
        [LBDS, "bench", str(rail / "Sp05.h5"), "--out", str(out), "--methods",
         "none,wiener,my-plugin", "--method", f"{mine}:deblur", "--detectors", "fast",
         "--scheduler", "synchronous", "--frames", "2", "--param", "deblur.nsr=0.02"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    document = json.loads((out / "results.json").read_text())
    info = document["run"]["method_info"]
    assert info["deblur"]["track"] == "non-blind" and info["deblur"]["version"] == "2.1"
    assert info["deblur"]["params"] == {"nsr": 0.02} and info["deblur"]["spec"].endswith(":deblur")
    assert info["my-plugin"]["origin"] == "entry point myplug 1.0"
    assert info["my-plugin"]["track"] == "blind" and info["my-plugin"]["version"] == "0.3"
    cells = document["splits"]["Sp05"]["detectors"]["fast"]
    assert set(cells) >= {"none", "wiener", "my-plugin", "deblur"}
    # the file's Wiener at nsr 0.02 restores the 15 px blur, the plugin only changes contrast
    assert cells["deblur"]["psnr"] > cells["none"]["psnr"] + 3
    tables = (out / "tables.md").read_text()
    assert "Mine" in tables and "Plugin" in tables and "Wiener" in tables


def test_gyro_aided_and_blind_baselines_restore(tmp_path: Path) -> None:
    """Gyro R-L draws its PSF from the IMU's turn (here the blur's own), blind R-L from the image;
    both restore a 12 px blur, gyro R-L about as well as R-L with the split's PSF."""
    write_split(tmp_path / "robot.h5", 12, rail=False, gyro_blur=True)
    run = run_bench(
        [tmp_path / "robot.h5"], methods=["none", "rl", "gyro-rl", "blind-rl"],
        detectors=["harris"], out=tmp_path / "rep", scheduler="synchronous",
        params={"gyro-rl": {"rows": 1, "cols": 1}},
    )  # fmt: skip
    cells = run.results["splits"]["robot"]["detectors"]["harris"]
    assert cells["gyro-rl"]["psnr"] > cells["none"]["psnr"] + 3, cells
    assert abs(cells["gyro-rl"]["psnr"] - cells["rl"]["psnr"]) < 1.0, cells
    assert cells["blind-rl"]["psnr"] > cells["none"]["psnr"] + 1, cells
    assert run.results["run"]["method_info"]["gyro-rl"]["track"] == "gyro-aided"


def test_method_errors_are_one_line(rail: Path, tmp_path: Path) -> None:
    mine = tmp_path / "my_method.py"
    mine.write_text(MY_METHOD)
    split, out = [rail / "Sp02.h5"], tmp_path / "rep"
    cases = (
        (f"{mine}:plain", "is not a benchmark method; decorate it with"),
        (f"{mine}:missing", "has no missing"),
        (f"{tmp_path / 'nowhere.py'}:deblur", "is not a file"),
        ("no_such_module_here:deblur", "cannot import no_such_module_here"),
        ("deblur", "give module:function or path/to/file.py:function"),
    )
    for spec, message in cases:
        with pytest.raises(ConfigError, match=message):
            run_bench(split, methods=["none"], method_specs=[spec], detectors=["fast"], out=out)
    renamed = tmp_path / "wiener.py"
    renamed.write_text(MY_METHOD.replace("def deblur", "def wiener"))
    with pytest.raises(ConfigError, match="its name 'wiener' is taken by built-in"):
        run_bench(split, methods=["none"], method_specs=[f"{renamed}:wiener"],
                  detectors=["fast"], out=out)  # fmt: skip
    with pytest.raises(ConfigError, match=r"--param deblur.nsr='x': give a float"):
        run_bench(split, methods=["none"], method_specs=[f"{mine}:deblur"], detectors=["fast"],
                  out=out, params={"deblur": {"nsr": "x"}})  # fmt: skip


def test_image_refinement_takes_out_what_the_gyro_left() -> None:
    """The translation the gyro cannot see (here 3.4, −2.1 px and a 0.4° turn) is found by ECC
    between two differently blurred frames; a frame of another view is refused."""
    rng = np.random.default_rng(2)
    scene = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 3.0)
    scene = (scene - scene.min()) / np.ptp(scene)
    moved = cv2.getRotationMatrix2D((160.0, 120.0), 0.4, 1.0)
    moved[:, 2] += (3.4, -2.1)
    reference = restoration.blur(scene, linear_psf(6, 0.3))
    partner = restoration.blur(
        cv2.warpAffine(scene, moved, (320, 240), borderMode=cv2.BORDER_REFLECT), linear_psf(9, 1.2)
    )
    refined = registration.refine_by_image(reference, partner)
    assert refined is not None
    inner = (slice(30, -30), slice(30, -30))
    before = np.sqrt(np.mean((partner - reference)[inner] ** 2))
    after = np.sqrt(np.mean((refined - reference)[inner] ** 2))
    assert after < 0.35 * before, (before, after)
    other = restoration.blur(np.rot90(scene, 2).copy(), linear_psf(6, 0.3))
    assert registration.refine_by_image(reference, other) is None


def test_sharp_references_score_above_the_blurred_frames_on_a_rendered_rail_split(
    rail_split: Path, tmp_path: Path
) -> None:
    """The rendered Sp05 set (50 px): its sharp references, scored as frames without blur (the
    detector's floor is the whole circle), beat the blurred frames for Harris and FAST; the
    thesis's counting (every detection in the full circle) scores higher still."""
    kw: dict[str, Any] = {"detectors": ["harris", "fast"], "frames": 4, "scheduler": "synchronous"}
    run = run_bench([rail_split], methods=["none", "sharp"], out=tmp_path / "ours", **kw)
    split = run.results["splits"]["Sp05"]
    for detector in ("harris", "fast"):
        cells = split["detectors"][detector]
        assert cells["sharp"]["fd_aroc"] > cells["none"]["fd_aroc"] + 0.2, (detector, cells)
        assert cells["sharp"]["psnr"] is None  # not scored against itself
    assert run.results["run"]["method_info"]["sharp"]["track"] == "reference"
    assert run.results["run"]["radius_floor_px"] == {"harris": 2.0, "fast": 3.5}
    tables = (tmp_path / "ours" / "tables.md").read_text()
    assert "Sharp" in tables and "reference" in tables
    thesis = run_bench(
        [rail_split], methods=["none"], out=tmp_path / "thesis", protocol="thesis", **kw
    )
    assert thesis.results["run"]["protocol"] == "thesis"
    assert thesis.results["run"]["matching_radius"] == "max(floor, blur_px / 2)"
    for detector in ("harris", "fast"):
        ours = split["detectors"][detector]["none"]["fd_aroc"]
        assert thesis.results["splits"]["Sp05"]["detectors"][detector]["none"]["fd_aroc"] > ours
    with pytest.raises(ConfigError, match="--protocol paper: choose lbds or thesis"):
        run_bench([rail_split], methods=["none"], out=tmp_path / "x", protocol="paper", **kw)


FAULTS = """
import resource, sys
import numpy as np
from lbds.tools.benchmark.execute import keep_freed_memory
print(keep_freed_memory() if sys.argv[1] == "keep" else None)
np.ones((960, 1280))  # first use of the heap
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    np.ones((960, 1280))  # a frame-sized temporary, freed at once
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="glibc's malloc")
def test_workers_reuse_freed_frames_despite_dasks_malloc_trim_setting() -> None:
    """Dask starts workers with MALLOC_TRIM_THRESHOLD_=65536: each 9.8 MB temporary would be
    mapped and zeroed afresh (7140 page faults for 20 here); the worker setup makes malloc
    reuse it (0)."""
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    faults = {}
    for mode in ("keep", "dask"):
        done = subprocess.run(
            [sys.executable, "-c", FAULTS, mode], env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
        took, count = done.stdout.split()
        assert took == ("True" if mode == "keep" else "None")
        faults[mode] = int(count)
    assert faults["dask"] > 2000 and faults["keep"] < 100


# --- methods of yours kept apart, their faults in one line (lbds.tools.benchmark.isolation) ---

FAULTY = """
import os, sys, time
import numpy as np
from lbds.tools import restoration
from lbds.tools.benchmark import method

@method(track="blind")
def raises(frame):
    scale = 2
    raise ValueError("boom")

@method(track="blind")
def exits(frame):
    sys.exit(3)

@method(track="blind")
def dies(frame):
    os._exit(7)

@method(track="blind")
def stuck(frame):
    time.sleep(600)

@method(track="blind")
def scale255(frame):
    return frame.image * 255

@method(track="non-blind")
def zero_psf(frame):
    frame.psf[...] = 0
    frame.image[...] = 0
    return frame.image

@method(track="non-blind", defaults={"nsr": 0.01})
def mine(frame, *, nsr):
    return restoration.wiener(frame.image, frame.psf[0, 0], nsr=nsr)
"""


@pytest.fixture
def faulty(tmp_path: Path) -> Path:
    path = tmp_path / "faulty.py"
    path.write_text(FAULTY)
    return path


def _bench(split: Path, out: Path, *specs: str, **options: Any) -> Any:
    return run_bench([split], methods=[], method_specs=list(specs), detectors=["fast"], out=out,
                     scheduler="synchronous", frames=1, **options)  # fmt: skip


def test_a_method_that_raises_or_exits_is_one_line_with_the_file_and_line(
    rail: Path, faulty: Path, tmp_path: Path
) -> None:
    """Row Q: an exception, sys.exit(3) in the method or sys.exit(4) at its import: exit 1 and
    one line naming the method, the frame and faulty.py:LINE; -v adds the traceback."""
    split = rail / "Sp02.h5"
    cases = {
        "raises": rf"method raises failed on frame 0 of Sp02-000 at {faulty}:10: ValueError: boom",
        "exits": rf"method exits failed on frame 0 of Sp02-000 at {faulty}:14: it called sys\.exit",
        "dies": r"method dies ended its process on frame 0 of Sp02-000 \(exit status 7\)",
    }
    for name, message in cases.items():
        with pytest.raises(ConfigError, match=message) as caught:
            _bench(split, tmp_path / name, f"{faulty}:{name}")
        assert name == "dies" or "Traceback" in "".join(caught.value.__notes__)
    at_import = tmp_path / "exits_at_import.py"
    at_import.write_text("import sys\n\nsys.exit(4)\n")
    with pytest.raises(ConfigError, match=rf"importing {at_import} failed at {at_import}:3: it "
                                          r"called sys.exit\(4\)"):  # fmt: skip
        _bench(split, tmp_path / "import", f"{at_import}:deblur")
    done = subprocess.run(
        [LBDS, "-v", "bench", str(split), "--out", str(tmp_path / "cli"), "--methods", "",
         "--method", f"{faulty}:raises", "--detectors", "fast", "--frames", "1",
         "--scheduler", "synchronous"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and lines[-1].startswith("lbds: error: method raises failed")
    assert f'File "{faulty}", line 10, in raises' in done.stderr  # -v: the traceback before it


def test_restored_frames_are_checked_with_the_methods_name() -> None:
    """Row R: inf, NaN, uint8, complex, 0–255 floats and the wrong shape are refused by name;
    a deconvolution's ringing beyond [0, 1] (median in range) is clipped, not refused."""
    from lbds.tools.benchmark.isolation import checked_image

    rng = np.random.default_rng(0)
    image = rng.uniform(0.1, 0.9, (6, 8)).astype(np.float32)
    nan = image.copy()
    nan[2, 3] = np.nan
    refused = {
        r"returned 48 NaN or infinite values \(of 48\)": np.full((6, 8), np.inf),
        "returned 1 NaN or infinite values": nan,
        "returned uint8 values .* divide by 255": (image * 255).astype(np.uint8),
        "returned complex64 values": image.astype(np.complex64),
        "returned an image of median 1.*: not on the scale": image * 255,
        r"returned a \(8, 6\) array for the \(6, 8\) frame 3 of s": image.T,
        "returned bool values": image > 0.5,
    }
    for message, returned in refused.items():
        with pytest.raises(ConfigError, match=f"method mine {message}"):
            checked_image("mine", returned, shape=(6, 8), at="frame 3 of s")
    ringing = (image - 0.5) * 6 + 0.5  # from -1.9 to 2.9, median 0.5
    clipped = checked_image("mine", ringing, shape=(6, 8), at="frame 3 of s")
    assert clipped.dtype == np.float32 and clipped.min() == 0 and clipped.max() == 1
    np.testing.assert_array_equal(clipped, np.clip(ringing, 0, 1).astype(np.float32))


def test_a_0_255_method_is_refused_and_wild_built_ins_are_not(
    rail: Path, faulty: Path, tmp_path: Path
) -> None:
    """Row R end to end (it scored FD-AROC 0.0 with exit 0); Wiener at nsr 1e-8 rings to ±11
    around a median of 0.5 and is scored as before."""
    with pytest.raises(ConfigError, match="method scale255 returned an image of median 1"):
        _bench(rail / "Sp05.h5", tmp_path / "rep", f"{faulty}:scale255")
    run = run_bench([rail / "Sp05.h5"], methods=["wiener"], detectors=["fast"], frames=1,
                    out=tmp_path / "wild", scheduler="synchronous",
                    params={"wiener": {"nsr": 1e-8}})  # fmt: skip
    assert 0 <= run.results["splits"]["Sp05"]["detectors"]["fast"]["wiener"]["fd_aroc"] <= 1


def test_a_method_writing_into_its_inputs_changes_no_other_methods_score(
    rail: Path, faulty: Path, tmp_path: Path
) -> None:
    """Row S: zero_psf zeroes frame.psf and frame.image in place; mine after it (Wiener with
    the PSF, as the built-in) scores as the built-in Wiener does. A built-in gets copies too."""
    from lbds.tools.benchmark.isolation import call_method
    from lbds.tools.benchmark.registry import Method, MethodInput

    run = run_bench([rail / "Sp05.h5"], methods=["wiener"], detectors=["fast"], frames=1,
                    method_specs=[f"{faulty}:zero_psf", f"{faulty}:mine"], out=tmp_path / "rep",
                    scheduler="synchronous")  # fmt: skip
    cells = run.results["splits"]["Sp05"]["detectors"]["fast"]
    assert list(cells) == ["wiener", "zero_psf", "mine"]
    for score in ("fd_aroc", "min_dist", "psnr", "ssim", "roc"):
        assert cells["mine"][score] == cells["wiener"][score], score
    assert cells["zero_psf"]["fd_aroc"] < cells["mine"]["fd_aroc"]

    def overwrite(frame: MethodInput) -> np.ndarray:
        frame.psf[...] = 0
        return frame.image

    psf = np.ones((1, 1, 3, 3), np.float32) / 9
    given = MethodInput(np.zeros((4, 4), np.float32), psf=psf, psf_centers=np.zeros((1, 1, 2)))
    call_method(Method("w", "non-blind", overwrite), given, {}, timeout_s=10)
    assert psf.sum() == pytest.approx(1.0)


def test_a_stuck_method_is_stopped_after_its_time_limit_in_a_dask_worker(
    rail: Path, faulty: Path, tmp_path: Path
) -> None:
    """Item 2: --method-timeout 2 ends a method sleeping 600 s on its first frame; through a
    local Dask cluster the only line on stderr is lbds's (a worker's error would be logged
    there with its traceback); the method's process is gone."""
    done = subprocess.run(
        [LBDS, "bench", str(rail / "Sp02.h5"), "--out", str(tmp_path / "rep"), "--methods",
         "none", "--method", f"{faulty}:stuck", "--detectors", "fast", "--frames", "1",
         "--workers", "1", "--method-timeout", "2"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        "lbds: error: method stuck was stopped on frame 0 of Sp02-000: still running after 2 s "
        "(--method-timeout S sets the limit per frame)"
    ]
    assert not _method_processes()


def _method_processes() -> list[str]:
    """The running processes of methods (:mod:`lbds.tools.benchmark.isolation`)."""
    found = []
    for path in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if b"isolation as i; i.serve" in path.read_bytes():
                found.append(path.parent.name)
        except OSError:  # it ended meanwhile
            continue
    return found


# --- the cache checked on reading (lbds.tools.benchmark.cache) --------------------------------


def _scores(document: Any) -> Any:
    """A results document's splits without the times (a recomputed unit takes its own)."""
    if isinstance(document, dict):
        return {k: _scores(v) for k, v in document.items() if k not in ("seconds_per_frame", "run")}
    return document


def test_a_damaged_or_changed_cache_entry_is_computed_again_and_counted(
    rail: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Row T: null, [1,2], a NaN fd_aroc, "frames": "x", "frames": [] (each with its hash made
    anew), a changed value (the hash no longer matches), cut JSON and 100000-deep JSON each give
    the first run's results again, that one unit recomputed and counted, the reason logged; the
    CLI says so in one warning and in its summary."""
    from lbds.tools.benchmark.cache import content_hash

    out = tmp_path / "rep"
    options: dict[str, Any] = {"methods": ["none"], "detectors": ["fast"], "out": out,
                               "scheduler": "synchronous", "frames": 2, "batch": 1}  # fmt: skip
    first = run_bench([rail / "Sp02.h5"], **options)
    entries = sorted((out / ".cache").glob("*.json"))
    assert first.computed == 2 and len(entries) == 2
    good = json.loads(entries[0].read_text())
    assert "content_hash" in good

    def changed(entry: dict[str, Any], value: float, *, rehash: bool) -> str:
        entry = json.loads(json.dumps(entry))
        entry["frames"][0]["detectors"]["fast"]["fd_aroc"] = value
        return json.dumps({**entry, "content_hash": content_hash(entry)} if rehash else entry)

    def rehashed(entry: dict[str, Any]) -> str:
        return json.dumps({**entry, "content_hash": content_hash(entry)})

    damage = {
        "null": ("null", "a JSON NoneType, not a record"),
        "list": ("[1, 2]", "a JSON list, not a record"),
        "nan": (changed(good, float("nan"), rehash=True), "fast: fd_aroc nan is not in [0, 1]"),
        "frames x": (rehashed({**good, "frames": "x"}), "frames is not a list of the unit's 1"),
        "frames []": (rehashed({**good, "frames": []}), "frames is not a list of the unit's 1"),
        "changed": (changed(good, 0.99, rehash=False), "does not match its content_hash"),
        "cut": (entries[0].read_text()[:100], "unreadable (JSONDecodeError)"),
        "deep": ("[" * 100_000 + "]" * 100_000, "unreadable (RecursionError)"),
    }
    for case, (text, reason) in damage.items():
        entries[0].write_text(text)
        with caplog.at_level("WARNING"):
            caplog.clear()
            again = run_bench([rail / "Sp02.h5"], **options)
        assert (again.computed, again.rejected) == (1, 1), case
        assert _scores(again.results) == _scores(first.results), case
        assert again.results["run"]["units_cache_rejected"] == 1
        assert [r.getMessage() for r in caplog.records if reason in r.getMessage()], case
    fresh = json.loads(entries[0].read_text())  # stored afresh
    assert fresh["content_hash"] == content_hash(fresh)
    assert fresh["frames"][0]["detectors"] == good["frames"][0]["detectors"]
    entries[1].write_text(changed(json.loads(entries[1].read_text()), 0.5, rehash=False))
    done = subprocess.run(
        [LBDS, "bench", str(rail / "Sp02.h5"), "--out", str(out), "--methods", "none",
         "--detectors", "fast", "--scheduler", "synchronous", "--frames", "2", "--batch", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    warning = done.stderr.strip().splitlines()
    assert len(warning) == 1 and "1 cache entry did not check and is computed again" in warning[0]
    assert "does not match its content_hash" in warning[0] and entries[1].name in warning[0]
    assert "2 work units (1 computed, 1 of which replace damaged cache entries, 1 cached)" in (
        " ".join(done.stdout.split())
    )
