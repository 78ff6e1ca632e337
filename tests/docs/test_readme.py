"""README.md and docs/: what `mkdocs build --strict` does not check (it never reads the README)."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
SNIPPET = re.compile(r'^\s*--8<-- "([^"]+)"', re.M)


def test_readme_is_short_and_keeps_the_two_commands() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    lines = text.splitlines()
    assert any(line.startswith("./demo.sh ") for line in lines)
    assert any(line.startswith("./test.sh ") for line in lines)


def test_readme_links_point_at_files_that_exist() -> None:
    targets = [t for t in LINK.findall(README.read_text(encoding="utf-8")) if "://" not in t]
    assert len(targets) >= 10  # the README links into docs/
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert not missing, f"README links to missing files: {missing}"


def test_readme_python_snippets_parse() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert blocks
    for block in blocks:
        ast.parse(block)


def test_every_bench_output_is_shown_on_a_page() -> None:
    included = {
        (DOCS / name).resolve()
        for page in DOCS.rglob("*.md")
        for name in SNIPPET.findall(page.read_text(encoding="utf-8"))
    }
    outputs = {path.resolve() for path in (DOCS / "bench").glob("*.txt")}
    assert outputs, "docs/bench/ holds the bench scripts' outputs"
    assert outputs <= included, f"not included by any page: {sorted(outputs - included)}"
