"""The layers contract (pyproject.toml, import-linter) holds, and fails on a reverse import.

``./test.sh`` runs ``lint-imports`` on the project itself; this test shows that the contract has
teeth: on a copy of the four packages it passes, and after one reverse import (``schemas``
importing ``tools``) it fails naming that import.
"""

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = str(Path(sys.executable).with_name("lint-imports"))
PACKAGES = ("schemas", "acquire", "dataset", "tools")


def _copy_of_the_project(target: Path) -> Path:
    """The four packages as ``target/lbds/<package>`` (lbds a namespace, as installed)."""
    for package in PACKAGES:
        shutil.copytree(
            ROOT / package,
            target / "lbds" / package,
            ignore=shutil.ignore_patterns("__pycache__", "static", "*.json", "*.yaml", "*.msg"),
        )
    contract = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = contract["contracts"][0]["layers"]
    (target / "setup.cfg").write_text(
        "[importlinter]\nroot_packages =\n"
        + "".join(f"    {name}\n" for name in contract["root_packages"])
        + "\n[importlinter:contract:layers]\nname = layers\ntype = layers\nlayers =\n"
        + "".join(f"    {name}\n" for name in layers)
    )
    return target


def _lint(folder: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(folder))
    return subprocess.run(
        [LINT_IMPORTS, "--config", str(folder / "setup.cfg"), "--no-cache"],
        capture_output=True,
        text=True,
        cwd=folder,
        env=env,
        timeout=300,
    )


def test_the_layers_contract_fails_on_a_reverse_import(tmp_path: Path) -> None:
    copy = _copy_of_the_project(tmp_path)
    kept = _lint(copy)
    assert kept.returncode == 0 and "1 kept, 0 broken" in kept.stdout, kept.stdout[-3000:]
    topics = copy / "lbds" / "schemas" / "topics.py"
    topics.write_text(topics.read_text() + "\nimport lbds.tools.cli  # a reverse import\n")
    broken = _lint(copy)
    assert broken.returncode == 1 and "0 kept, 1 broken" in broken.stdout, broken.stdout[-3000:]
    assert "lbds.schemas.topics -> lbds.tools.cli" in broken.stdout
