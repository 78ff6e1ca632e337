"""The layers contract (pyproject.toml, import-linter) holds, and fails on a reverse import; the
library layers name no command-line option; no module uses another's private name.

``./test.sh`` runs ``lint-imports`` on the project itself; this test shows that the contract has
teeth: on a copy of the four packages it passes, and after one reverse import (``schemas``
importing ``tools``) it fails naming that import. The two other checks read the source (``ast``)
and each is shown to find a planted case.
"""

import ast
import os
import re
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


# --- errors where they belong, and no private name across modules (issue 20, item 4) -------------

#: The library layers: they name the thing at fault and the problem, never a command-line option
#: (the CLI adds those: :mod:`lbds.schemas.errors`, :func:`lbds.tools.cli.options.options_named`).
LIBRARY = ("schemas", "acquire", "dataset")
#: Every tree whose Python may import lbds.
IMPORTERS = (*PACKAGES, "tests", "bench")
#: ``--word`` as an option is spelt (not ``---``, not ``a--b``).
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:-[a-z0-9]+)*\b")
#: ``from lbds… import _name`` inside a string (a script a test runs in a subprocess).
QUOTED_IMPORT = re.compile(r"from\s+lbds[\w.]*\s+import\s+\(?[^)\n]*?(?<![\w.])(_[A-Za-z]\w*)")


def _python_files(*trees: str) -> list[Path]:
    """The trees' Python files, but this one (it plants cases)."""
    return sorted(
        path
        for tree in trees
        for path in (ROOT / tree).rglob("*.py")
        if "__pycache__" not in path.parts and path != Path(__file__).resolve()
    )


def _where(path: Path, node: ast.AST) -> str:
    name = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    return f"{name}:{getattr(node, 'lineno', 0)}"


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def cli_flags_in(path: Path) -> list[str]:
    """Every ``--flag`` in a string literal of ``path``: messages, f-strings and docstrings."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            found += [f"{_where(path, node)}: {m}" for m in FLAG.findall(node.value)]
    return found


def private_imports_in(path: Path) -> list[str]:
    """Every use of another module's ``_name``: ``from lbds.m import _name``, ``m._name`` for an
    imported lbds module or name ``m``, ``monkeypatch.setattr(m, "_name", …)``, and
    ``from lbds.m import _name`` in a string (a script run in a subprocess)."""
    tree = ast.parse(path.read_text(), str(path))
    imported: set[str] = set()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (
            node.level or (node.module or "").startswith("lbds")
        ):
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"{_where(path, node)}: from {node.module} import {alias.name}")
                imported.add(alias.asname or alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("lbds"):
                    imported.add(alias.asname or alias.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in imported:
                found.append(f"{_where(path, node)}: {ast.unparse(node)}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "setattr"
            and len(node.args) >= 2
            and isinstance(node.args[0], ast.Name)
            and node.args[0].id in imported
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
            and _private(node.args[1].value)
        ):
            found.append(
                f"{_where(path, node)}: setattr({node.args[0].id}, {node.args[1].value!r})"
            )
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            found += [
                f"{_where(path, node)}: import of {m} in a string"
                for m in QUOTED_IMPORT.findall(node.value)
            ]
    return found


def test_the_library_layers_name_no_command_line_option() -> None:
    """schemas, acquire and dataset say what is wrong in their own words (docstrings included:
    what a function backs is said by the command's name, ``lbds record``, not its options)."""
    found = [flag for path in _python_files(*LIBRARY) for flag in cli_flags_in(path)]
    assert not found, "\n".join(found)


def test_no_module_uses_another_modules_private_name() -> None:
    """A name another module (or a test) needs is public, with a real name: no ``_name`` crosses a
    module boundary, in imports, attribute access, monkeypatching or a subprocess's script."""
    found = [use for path in _python_files(*IMPORTERS) for use in private_imports_in(path)]
    assert not found, "\n".join(found)


def test_the_checks_see_what_they_look_for(tmp_path: Path) -> None:
    """Each check finds a planted case: a flag in a message, a private name in each form."""
    library = tmp_path / "module.py"
    library.write_text(
        'def f(x):\n    raise ValueError(f"{x}: give --calibration FILE")\n'
        'MESSAGE = "a-b--c, ---, -- and --9 are no options"\n'
    )
    assert [line.split(": ", 1)[1] for line in cli_flags_in(library)] == ["--calibration"]
    user = tmp_path / "user.py"
    user.write_text(
        "from lbds.tools.cli.options import (\n    OUT,\n    _hidden,\n)\n"
        "import lbds.dataset.psf as psf\n"
        "from lbds.tools.restoration import boundary\n"
        "def test(monkeypatch):\n"
        "    psf._kernel(1)\n"
        '    monkeypatch.setattr(boundary, "_CACHE", None)\n'
        "    self._fine = 1\n"
        'SCRIPT = "from lbds.tools.benchmark.execute import _keep\\nprint(1)"\n'
    )
    found = sorted(line.split(": ", 1)[1] for line in private_imports_in(user))
    assert found == [
        "from lbds.tools.cli.options import _hidden",
        "import of _keep in a string",
        "psf._kernel",
        "setattr(boundary, '_CACHE')",
    ]
