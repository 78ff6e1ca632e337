"""The wheel holds every file of the package folders (a data file missed is a broken install)."""

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The top-level package folders and where they install (pyproject.toml's package-dir).
FOLDERS = {
    folder: package.replace(".", "/")
    for package, folder in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"][
        "setuptools"
    ]["package-dir"].items()
    if "/" not in folder
}


def test_the_wheel_holds_every_tracked_file_of_the_packages(tmp_path: Path) -> None:
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    source = tmp_path / "source"  # a copy: setuptools builds in the tree it is given
    for path in tracked:
        if (ROOT / path).is_file():
            (source / path).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / path, source / path)
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
         "--wheel-dir", str(tmp_path), str(source)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    assert "warning" not in built.stderr.lower().replace("byte-compiling is disabled", ""), (
        built.stderr
    )
    (wheel,) = tmp_path.glob("lbds-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    packaged = [path for path in tracked if path.split("/", 1)[0] in FOLDERS]
    assert packaged
    missing = [
        path
        for path in packaged
        if FOLDERS[path.split("/", 1)[0]] + "/" + path.split("/", 1)[1] not in names
    ]
    assert missing == []
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "License-Expression: BSD-3-Clause" in text
    assert "pyusb" not in text
