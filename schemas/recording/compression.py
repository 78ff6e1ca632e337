"""How a recording's chunks are compressed: ``zstd`` at a chosen level (1 by default), ``lz4``,
or ``none``.

Measured once by hand (2026-12-25, CPU time on one core): on real EuRoC frames zstd at level 1
compresses 4–5× faster than at mcap's default level 3 for 3 % more bytes (ratio 1.26 against
1.30; FOG samples 2.91 against 2.96); lz4 is faster still and compresses less (1.09, 1.99).
Every reader of MCAP (rosbags, Foxglove, the ``mcap`` CLI) reads all three.

mcap's writer compresses each chunk with ``zstandard.compress(data)`` at level 3; a
:class:`RecordingWriter` sets, for its own thread, the level that call uses
(:class:`ZstdLevel`), and leaves level 3 to anyone else writing MCAP in the same process.
"""

import re
import threading
from dataclasses import dataclass
from typing import Any

import mcap.writer
import zstandard
from mcap.writer import CompressionType

from lbds.schemas.errors import ConfigError

MCAP_DEFAULT_ZSTD_LEVEL = 3


@dataclass(frozen=True)
class ChunkCompression:
    """A chunk codec and, for zstd, its level (1 … 22)."""

    codec: str = "zstd"
    level: int | None = 1

    def __post_init__(self) -> None:
        if self.codec not in ("zstd", "lz4", "none"):
            raise ConfigError(
                f"compression {self.codec!r}: give zstd, zstd:LEVEL (1-22), lz4 or none",
                parameter="compression",
            )
        if self.codec == "zstd" and not (isinstance(self.level, int) and 1 <= self.level <= 22):
            raise ConfigError(
                f"compression zstd:{self.level}: the zstd level is 1 (fastest) … 22",
                parameter="compression",
            )
        if self.codec != "zstd" and self.level is not None:
            raise ConfigError(
                f"compression {self.codec}:{self.level}: only zstd takes a level",
                parameter="compression",
            )

    @classmethod
    def parse(cls, text: str) -> "ChunkCompression":
        """``zstd`` (level 1), ``zstd:5``, ``lz4`` or ``none``.

        Raises:
            ConfigError: anything else.
        """
        match = re.fullmatch(r"\s*([a-z0-9]+)(?::(\d+))?\s*", text.lower())
        if match is None:
            raise ConfigError(
                f"compression {text!r}: give zstd, zstd:LEVEL (1-22), lz4 or none",
                parameter="compression",
            )
        codec, level = match.group(1), match.group(2)
        if codec == "zstd":
            return cls("zstd", 1 if level is None else int(level))
        return cls(codec, None if level is None else int(level))

    def __str__(self) -> str:
        return self.codec if self.level is None else f"{self.codec}:{self.level}"

    @property
    def mcap_type(self) -> CompressionType:
        return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(
            self.codec, CompressionType.NONE
        )


DEFAULT_COMPRESSION = ChunkCompression()


class _ZstdAtLevel:
    """Stands in for the ``zstandard`` module inside ``mcap.writer``: ``compress`` at the level
    the calling thread set (:class:`ZstdLevel`), else at mcap's own level 3."""

    def __init__(self) -> None:
        self.local = threading.local()

    def compress(self, data: bytes) -> bytes:
        level = getattr(self.local, "level", None) or MCAP_DEFAULT_ZSTD_LEVEL
        compressors = self.local.__dict__.setdefault("compressors", {})
        if level not in compressors:  # a compressor is not shared between threads
            compressors[level] = zstandard.ZstdCompressor(level=level)
        return bytes(compressors[level].compress(data))

    def __getattr__(self, name: str) -> Any:  # anything else mcap may use of the module
        return getattr(zstandard, name)


_ZSTD = _ZstdAtLevel()
setattr(mcap.writer, "zstandard", _ZSTD)  # noqa: B010 (replaces the module mcap's writer uses)


class ZstdLevel:
    """Within ``with``, mcap's writer compresses this thread's zstd chunks at ``compression``'s
    level (nothing changes for lz4 and none). Reusable; not to be nested across threads."""

    def __init__(self, compression: ChunkCompression) -> None:
        self.level = compression.level if compression.codec == "zstd" else None
        self._previous: int | None = None

    def __enter__(self) -> None:
        if self.level is not None:
            self._previous = getattr(_ZSTD.local, "level", None)
            _ZSTD.local.level = self.level

    def __exit__(self, *exc: object) -> None:
        if self.level is not None:
            _ZSTD.local.level = self._previous
