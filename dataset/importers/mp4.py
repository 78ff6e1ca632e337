"""The boxes of an MP4 / QuickTime file that an import needs: its tracks and their samples.

ISO/IEC 14496-12 (and Apple's QuickTime File Format, which GoPro writes): a file is a sequence
of boxes, each a big-endian u32 size (1: a u64 size follows the type; 0: to the end of the
enclosing box) and a four-character type. The ``moov`` box holds one ``trak`` per track; each
track's ``mdia`` has ``mdhd`` (its timescale), ``hdlr`` (its handler: ``vide``, ``soun``,
``meta``, ``tmcd``) and ``minf/stbl``, the sample table: ``stsd`` (the sample entry's format:
``avc1``, ``hvc1``, ``gpmd``), ``stts`` (decode durations), ``ctts`` (composition offsets,
where frames are reordered), ``stsz`` (sizes), ``stsc`` (samples per chunk) and ``stco`` /
``co64`` (chunk offsets). ``edts/elst`` (the edit list) shifts the track's media time onto the
movie's: an empty edit (media time −1) delays it, the first real edit's media time is the media
time shown at that point.

:func:`parse_moov` is pure (the ``moov`` box's bytes in, tracks out); :func:`read_moov` finds that
box in a file by seeking over the others (the media data, ``mdat``, is never read whole).
"""

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Seconds from 1904-01-01 (the MP4 epoch) to 1970-01-01 (the UNIX epoch).
MP4_EPOCH_TO_UNIX_S = 2_082_844_800
#: The most samples a track may have (10 hours at 1,800 frames/s); more is a garbled table.
MAX_SAMPLES = 1 << 26
#: Boxes whose payload is a sequence of boxes (the ones the tracks are found in).
_CONTAINERS = frozenset({"moov", "trak", "mdia", "minf", "stbl", "edts"})


@dataclass(frozen=True)
class Box:
    """One box: its type and where its payload lies in the bytes it was found in.

    Attributes:
        kind: the four-character type (``moov``, ``trak``, …).
        start: the payload's first byte (after the header).
        end: one past its last byte.
    """

    kind: str
    start: int
    end: int


def boxes(data: bytes, start: int = 0, end: int | None = None) -> list[Box]:
    """The boxes laid end to end in ``data[start:end]``.

    Raises:
        InputError: a box header that does not fit (a truncated or garbled file).
    """
    stop = len(data) if end is None else end
    found: list[Box] = []
    position = start
    while position + 8 <= stop:
        size, kind_bytes = struct.unpack_from(">I4s", data, position)
        header = 8
        if size == 1:
            if position + 16 > stop:
                raise InputError(f"box at byte {position}: truncated 64-bit size")
            (size,) = struct.unpack_from(">Q", data, position + 8)
            header = 16
        elif size == 0:
            size = stop - position
        kind = kind_bytes.decode("latin-1")
        if size < header or position + size > stop:
            raise InputError(
                f"box {kind!r} at byte {position}: size {size} does not fit its container "
                f"({stop - position} bytes left; the file is truncated or not an MP4)"
            )
        found.append(Box(kind, position + header, position + size))
        position += size
    return found


def _child(data: bytes, parent: Box, kind: str) -> Box | None:
    return next((box for box in boxes(data, parent.start, parent.end) if box.kind == kind), None)


def _need(data: bytes, parent: Box, kind: str, track: int) -> Box:
    box = _child(data, parent, kind)
    if box is None:
        raise InputError(f"track {track}: no {kind!r} box in {parent.kind!r}")
    return box


def _full_box_table(data: bytes, box: Box, fmt: str, *, skip: int = 0) -> NDArray[np.int64]:
    """(N, k) the table of a full box: version/flags, ``skip`` bytes, u32 count, rows of ``fmt``."""
    width = struct.calcsize(fmt)
    if box.end - box.start < 8 + skip:
        raise InputError(f"{box.kind!r} box of {box.end - box.start} bytes: too short")
    (count,) = struct.unpack_from(">I", data, box.start + 4 + skip)
    first = box.start + 8 + skip
    if first + count * width > box.end:
        raise InputError(
            f"{box.kind!r} box: {count} entries do not fit its {box.end - first} bytes"
        )
    dtype = np.dtype([(f"f{k}", ">" + code) for k, code in enumerate(fmt.lstrip(">"))])
    table = np.frombuffer(data, dtype=dtype, count=count, offset=first)
    return np.column_stack([table[name].astype(np.int64) for name in dtype.names or ()])


@dataclass(frozen=True)
class Track:
    """One track of a movie and its samples (module docstring).

    Attributes:
        number: its position among the ``trak`` boxes, from 1.
        handler: the ``hdlr`` handler type (``vide``, ``soun``, ``meta``, ``tmcd``).
        name: the ``hdlr`` name (``GoPro AVC``, ``GoPro MET``), stripped.
        sample_format: the first ``stsd`` entry's format (``avc1``, ``gpmd``, …).
        timescale: the ``mdhd`` units per second.
        offsets: (N,) each sample's byte offset in the file.
        sizes: (N,) each sample's size in bytes.
        decode_times: (N,) each sample's decode time, timescale units from the track's start.
        durations: (N,) each sample's duration, timescale units.
        composition_offsets: (N,) ``ctts`` (zero without one), timescale units.
        media_start: the media time the edit list starts the track at (0 without one).
        delay: the edit list's empty edit, timescale units (0 without one).
    """

    number: int
    handler: str
    name: str
    sample_format: str
    timescale: int
    offsets: NDArray[np.int64] = field(repr=False)
    sizes: NDArray[np.int64] = field(repr=False)
    decode_times: NDArray[np.int64] = field(repr=False)
    durations: NDArray[np.int64] = field(repr=False)
    composition_offsets: NDArray[np.int64] = field(repr=False)
    media_start: int = 0
    delay: int = 0

    @property
    def presentation_times(self) -> NDArray[np.int64]:
        """(N,) each sample's presentation time on the movie's clock, timescale units (decode
        order; sort it for display order)."""
        return self.decode_times + self.composition_offsets - self.media_start + self.delay

    def presentation_ns(self) -> NDArray[np.int64]:
        """(N,) the presentation times in display order, integer ns (rounded half up)."""
        units = np.sort(self.presentation_times)
        return (units * 1_000_000_000 + self.timescale // 2) // self.timescale


def _hdlr(data: bytes, box: Box) -> tuple[str, str]:
    handler = data[box.start + 8 : box.start + 12].decode("latin-1")
    raw = data[box.start + 24 : box.end]
    if raw and raw[0] == len(raw) - 1:  # QuickTime: a Pascal string
        raw = raw[1:]
    name = raw.split(b"\0", 1)[0].decode("latin-1", errors="replace").strip()
    return handler, name


def _mdhd_timescale(data: bytes, box: Box) -> int:
    version = data[box.start]
    (timescale,) = struct.unpack_from(">I", data, box.start + (20 if version == 1 else 12))
    return int(timescale)


def _chunk_offsets(data: bytes, stbl: Box, track: int) -> NDArray[np.int64]:
    stco = _child(data, stbl, "stco")
    if stco is not None:
        return _full_box_table(data, stco, ">I")[:, 0]
    co64 = _child(data, stbl, "co64")
    if co64 is None:
        raise InputError(f"track {track}: no 'stco' or 'co64' box (no sample offsets)")
    return _full_box_table(data, co64, ">Q")[:, 0]


def _sample_offsets(
    sizes: NDArray[np.int64], chunks: NDArray[np.int64], stsc: NDArray[np.int64], track: int
) -> NDArray[np.int64]:
    offsets = np.zeros(len(sizes), dtype=np.int64)
    sample = 0
    for k, chunk_offset in enumerate(chunks):
        row = int(np.searchsorted(stsc[:, 0], k + 1, side="right")) - 1
        if row < 0:
            raise InputError(f"track {track}: 'stsc' does not start at chunk 1")
        position = int(chunk_offset)
        for _ in range(int(stsc[row, 1])):
            if sample >= len(sizes):
                return offsets
            offsets[sample] = position
            position += int(sizes[sample])
            sample += 1
    if sample < len(sizes):
        raise InputError(
            f"track {track}: its chunks hold {sample} samples, 'stsz' lists {len(sizes)}"
        )
    return offsets


def _edits(data: bytes, trak: Box, movie_timescale: int, timescale: int) -> tuple[int, int]:
    edts = _child(data, trak, "edts")
    elst = None if edts is None else _child(data, edts, "elst")
    if elst is None:
        return 0, 0
    version = data[elst.start]
    rows = _full_box_table(data, elst, ">QqI" if version == 1 else ">IiI")
    delay, media_start = 0, 0
    for duration, media_time, _rate in rows:
        if media_time == -1:
            delay += int(duration) * timescale // max(movie_timescale, 1)
            continue
        media_start = int(media_time)
        break
    return media_start, delay


def _track(data: bytes, trak: Box, number: int, movie_timescale: int) -> Track:
    mdia = _need(data, trak, "mdia", number)
    handler, name = _hdlr(data, _need(data, mdia, "hdlr", number))
    timescale = _mdhd_timescale(data, _need(data, mdia, "mdhd", number))
    if timescale <= 0:
        raise InputError(f"track {number}: 'mdhd' timescale {timescale} is not positive")
    stbl = _need(data, _need(data, mdia, "minf", number), "stbl", number)
    stsd = _need(data, stbl, "stsd", number)
    sample_format = data[stsd.start + 12 : stsd.start + 16].decode("latin-1")
    stsz = _need(data, stbl, "stsz", number)
    stts = _full_box_table(data, _need(data, stbl, "stts", number), ">II")
    timed = int(np.sum(stts[:, 0]))
    (uniform, count) = struct.unpack_from(">II", data, stsz.start + 4)
    if count != timed:  # checked before anything is allocated by these counts
        raise InputError(f"track {number}: 'stts' times {timed} samples, 'stsz' lists {count}")
    if count > MAX_SAMPLES:
        raise InputError(f"track {number}: {count} samples (garbled: more than {MAX_SAMPLES})")
    if uniform:
        sizes = np.full(count, uniform, dtype=np.int64)
    else:
        sizes = _full_box_table(data, stsz, ">I", skip=4)[:, 0]
    durations = np.repeat(stts[:, 1], stts[:, 0])
    ctts_box = _child(data, stbl, "ctts")
    if ctts_box is None:
        composition = np.zeros(len(sizes), dtype=np.int64)
    else:  # version 1 offsets are signed; version 0 ones are read as signed too (as FFmpeg does)
        ctts = _full_box_table(data, ctts_box, ">Ii")
        if int(np.sum(ctts[:, 0])) > len(sizes):
            raise InputError(f"track {number}: 'ctts' covers more samples than 'stsz' lists")
        composition = np.repeat(ctts[:, 1], ctts[:, 0])
        composition = np.pad(composition, (0, len(sizes) - len(composition)))
    stsc = _full_box_table(data, _need(data, stbl, "stsc", number), ">III")
    offsets = _sample_offsets(sizes, _chunk_offsets(data, stbl, number), stsc, number)
    decode = np.concatenate([[0], np.cumsum(durations)[:-1]]).astype(np.int64)
    media_start, delay = _edits(data, trak, movie_timescale, timescale)
    return Track(
        number=number, handler=handler, name=name, sample_format=sample_format,
        timescale=timescale, offsets=offsets, sizes=sizes, decode_times=decode,
        durations=durations, composition_offsets=composition, media_start=media_start,
        delay=delay,
    )  # fmt: skip


@dataclass(frozen=True)
class Movie:
    """A movie's header and tracks.

    Attributes:
        creation_unix_s: ``mvhd`` creation time in UNIX seconds (None when unset: 0 in the file).
        timescale: the ``mvhd`` units per second.
        tracks: every track, in file order.
        user_data: the ``udta`` boxes' payloads by type (a GoPro's ``GPMF`` global settings,
            ``FIRM``, …), the first of each type.
    """

    creation_unix_s: int | None
    timescale: int
    tracks: tuple[Track, ...]
    user_data: dict[str, bytes] = field(default_factory=dict, repr=False)

    def track(self, *, handler: str, sample_format: str | None = None) -> Track | None:
        """The first track with ``handler`` (and ``sample_format``), None without one."""
        for track in self.tracks:
            if track.handler == handler and sample_format in (None, track.sample_format):
                return track
        return None


def parse_moov(data: bytes) -> Movie:
    """The movie a ``moov`` box's payload describes (module docstring).

    Args:
        data: the ``moov`` box's payload (after its 8- or 16-byte header).

    Raises:
        InputError: no ``mvhd``, or a track whose boxes do not fit, are shorter than their fixed
            fields, or disagree.
    """
    try:
        return _movie(data)
    except (struct.error, IndexError) as err:  # a box shorter than its fixed fields
        raise InputError("a box in 'moov' is shorter than its fixed fields (truncated)") from err


def _movie(data: bytes) -> Movie:
    top = Box("moov", 0, len(data))
    mvhd = _child(data, top, "mvhd")
    if mvhd is None:
        raise InputError("no 'mvhd' box in 'moov' (not an MP4 movie)")
    version = data[mvhd.start]
    if version == 1:
        created, _, timescale = struct.unpack_from(">QQI", data, mvhd.start + 4)
    else:
        created, _, timescale = struct.unpack_from(">III", data, mvhd.start + 4)
    unix = int(created) - MP4_EPOCH_TO_UNIX_S
    traks = [box for box in boxes(data) if box.kind == "trak"]
    tracks = tuple(_track(data, box, k, int(timescale)) for k, box in enumerate(traks, start=1))
    user_data: dict[str, bytes] = {}
    for udta in (box for box in boxes(data) if box.kind == "udta"):
        for item in boxes(data, udta.start, udta.end):
            user_data.setdefault(item.kind, bytes(data[item.start : item.end]))
    return Movie(unix if created and unix > 0 else None, int(timescale), tracks, user_data)


def read_moov(path: Path) -> bytes:
    """The payload of the file's ``moov`` box, found by seeking over the top-level boxes.

    Raises:
        InputError: the file cannot be read, or has no ``moov`` box (the file is named).
    """
    try:
        with path.open("rb") as f:
            f.seek(0, 2)
            length = f.tell()
            position = 0
            while position + 8 <= length:
                f.seek(position)
                head = f.read(16)
                size, kind = struct.unpack_from(">I4s", head)
                header = 8
                if size == 1 and len(head) == 16:
                    (size,) = struct.unpack_from(">Q", head, 8)
                    header = 16
                elif size == 0:
                    size = length - position
                if size < header:
                    raise InputError(f"{path}: box at byte {position} has size {size}")
                if kind == b"moov":
                    f.seek(position + header)
                    payload = f.read(size - header)
                    if len(payload) != size - header:
                        raise InputError(f"{path}: its 'moov' box is truncated")
                    return payload
                position += size
    except OSError as err:
        raise InputError(f"{path}: cannot read it ({err.strerror})") from err
    raise InputError(f"{path}: no 'moov' box (not an MP4/QuickTime file, or a truncated one)")


def read_movie(path: Path) -> Movie:
    """The movie of the MP4 at ``path`` (:func:`read_moov`, :func:`parse_moov`).

    Raises:
        InputError: the file is not a readable MP4 (the file is named).
    """
    moov = read_moov(path)
    try:
        return parse_moov(moov)
    except InputError as err:
        raise InputError(f"{path}: {err}") from err


def read_samples(path: Path, track: Track) -> list[bytes]:
    """Every sample of ``track`` (small tracks: telemetry), in decode order.

    Raises:
        InputError: the file cannot be read, or a sample lies past its end.
    """
    samples: list[bytes] = []
    try:
        with path.open("rb") as f:
            for offset, size in zip(track.offsets, track.sizes, strict=True):
                f.seek(int(offset))
                sample = f.read(int(size))
                if len(sample) != size:
                    raise InputError(
                        f"{path}: track {track.number}'s sample at byte {offset} runs past the "
                        "end of the file (truncated)"
                    )
                samples.append(sample)
    except OSError as err:
        raise InputError(f"{path}: cannot read it ({err.strerror})") from err
    return samples
