"""MkDocs hook: let mkdocstrings find ``lbds.<package>`` in the repository's top-level folders.

lbds's packages live in ``schemas/``, ``acquire/``, ``dataset/`` and ``tools/`` (pyproject's
package-dir), so no folder is named ``lbds`` and griffe cannot find ``lbds.schemas`` by path.
Before the build this makes ``build/docs-api/lbds/<package>`` links to those folders, the search
path mkdocs.yml gives the Python handler, with an ``__init__.py`` so that griffe takes that folder
for the whole of ``lbds`` (not the ``lbds`` console script beside ``.venv/bin/mkdocs``).
"""

from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("schemas", "acquire", "dataset", "tools")


def on_config(config: Any) -> Any:
    """Make the links (again, if the folder was removed) and leave the config as it is."""
    tree = ROOT / "build" / "docs-api" / "lbds"
    tree.mkdir(parents=True, exist_ok=True)
    (tree / "__init__.py").write_text('"""lbds (the folders linked beside this file)."""\n')
    for name in PACKAGES:
        link = tree / name
        if not link.is_symlink():
            link.symlink_to(ROOT / name, target_is_directory=True)
    return config
