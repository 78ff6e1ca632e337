"""`--compression` of `lbds import` and `lbds record`: the chunks and `lbds.run` say it."""

import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import META_RUN

LBDS = str(Path(sys.executable).with_name("lbds"))
EUROC = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "euroc-v101-micro"


def lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, timeout=300)


def test_an_import_compressed_with_lz4_says_so_in_its_chunks_and_run_record(
    tmp_path: Path,
) -> None:
    out = tmp_path / "v101.mcap"
    done = lbds("import", EUROC, "--out", out, "--exposure", "0.002", "--compression", "lz4")
    assert done.returncode == 0, done.stderr
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and {c.compression for c in summary.chunk_indexes} == {"lz4"}
    with Recording(out) as rec:
        assert rec.metadata()[META_RUN]["chunk_compression"] == "lz4"


def test_a_wrong_codec_is_one_line_naming_the_option(tmp_path: Path) -> None:
    for command in (
        ["import", EUROC, "--out", tmp_path / "x.mcap", "--exposure", "0.002"],
        ["record", "--rig", tmp_path / "rig.yaml", "--out", tmp_path / "y.mcap"],
    ):
        done = lbds(*command, "--compression", "gzip")
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 1 and len(lines) == 1, done.stderr
        assert "compression 'gzip': give zstd, zstd:LEVEL (1-22), lz4 or none" in lines[0]
        assert "--compression" in lines[0]
    assert list(tmp_path.iterdir()) == []
