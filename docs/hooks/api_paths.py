"""MkDocs hook: let mkdocstrings find ``lbds.<package>`` in the repository's top-level folders.

lbds's packages live in ``schemas/``, ``acquire/``, ``dataset/`` and ``tools/`` (pyproject's
package-dir), so no folder is named ``lbds`` and griffe cannot find ``lbds.schemas`` by path.
When mkdocs loads this hook it makes ``build/docs-api/lbds/<package>`` links to those folders,
the search path mkdocs.yml gives the Python handler, with an ``__init__.py`` so that griffe takes
that folder for the whole of ``lbds`` (not the ``lbds`` console script beside
``.venv/bin/mkdocs``).
"""

from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("schemas", "acquire", "dataset", "tools")


def link_packages() -> None:
    """Make the links (again, if the folder was removed)."""
    tree = ROOT / "build" / "docs-api" / "lbds"
    tree.mkdir(parents=True, exist_ok=True)
    (tree / "__init__.py").write_text('"""lbds (the folders linked beside this file)."""\n')
    for name in PACKAGES:
        link = tree / name
        if not link.is_symlink():
            link.symlink_to(ROOT / name, target_is_directory=True)


# At import, when mkdocs loads this hook: mkdocstrings's handler reads its search paths in its
# own on_config, which runs before a hook's (in a fresh clone the folder did not exist then).
link_packages()


def on_config(config: Any) -> Any:
    """Make the links again (``mkdocs serve`` reloads the config) and leave it as it is."""
    link_packages()
    return config
