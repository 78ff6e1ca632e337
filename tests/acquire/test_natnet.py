"""The NatNet codec: real Motive 2.1 traffic, SampleClient's decoding of it, layouts, fuzzing."""

import ast
import contextlib
import importlib.util
import itertools
import re
import struct
import sys
from dataclasses import replace
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lbds.acquire import natnet as nn

FIXTURES = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "natnet-3.0"
V3 = nn.Version(3, 0, 0, 0)
VERSIONS = [nn.Version(*mm) for mm in nn.KNOWN_VERSIONS]


def _load_pcapng() -> ModuleType:
    """tests/acquire/pcapng.py (tests are not a package; pytest runs in importlib mode)."""
    name = "lbds_tests_pcapng"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("pcapng.py"))
        assert spec and spec.loader
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def fixture(name: str) -> bytes:
    return (FIXTURES / name).read_bytes()


# --- the single-packet fixtures (values from the fixture README, checked against SampleClient) --


def test_frame_fixture_decodes_to_the_readme_values() -> None:
    frame = nn.decode(fixture("mocapframe_packet_v3.bin"), V3)
    assert isinstance(frame, nn.Frame)
    assert frame.frame_number == 162734
    assert frame.marker_sets == ()
    assert len(frame.other_markers) == 5
    (body,) = frame.rigid_bodies
    assert body.body_id == 2
    assert body.position == pytest.approx((0.1744466, 1.4471314, -0.7343040), abs=1e-7)
    assert body.orientation_xyzw == pytest.approx(
        (-0.05459423, 0.5099482, 0.04370357, -0.8573577), abs=1e-7
    )
    assert body.mean_error == pytest.approx(0.0005152203, rel=1e-6)
    assert body.tracking_valid
    assert frame.skeletons == ()
    assert len(frame.labeled_markers) == 6
    first, last = frame.labeled_markers[0], frame.labeled_markers[-1]
    assert (first.model_id, first.marker_id) == (2, 1)
    assert first.position == pytest.approx((0.1272162, 1.5050275, -0.8858284), abs=1e-7)
    assert first.size == pytest.approx(0.02143982, rel=1e-6)
    assert first.params == 10
    assert (first.occluded, first.point_cloud_solved, first.model_solved) == (False, True, False)
    assert first.residual == pytest.approx(0.0002074828, rel=1e-6)
    assert (last.model_id, last.marker_id) == (0, 50007)
    assert frame.force_plates == frame.devices == ()
    assert (frame.timecode, frame.timecode_subframe) == (0, 0)
    assert f"{frame.timestamp_s:.3f}" == "1356.117"
    assert frame.timestamp_s == pytest.approx(162734 / 120, abs=1e-9)  # Motive's 120 Hz count
    assert frame.stamp_camera_mid_exposure == 1416497730518
    assert frame.stamp_data_received == 1416497745808
    assert frame.stamp_transmit == 1416497748722
    assert frame.params == 0
    assert not frame.is_recording and not frame.tracked_models_changed


def test_occluded_frame_fixture_has_its_marker_sets_and_one_marker_flagged_occluded() -> None:
    frame = nn.decode(fixture("mocapframe_packet_occluded_v3.bin"), V3)
    assert isinstance(frame, nn.Frame)
    assert [ms.name for ms in frame.marker_sets] == ["FakeTree", "all"]
    assert [len(ms.positions) for ms in frame.marker_sets] == [5, 5]
    (body,) = frame.rigid_bodies
    assert body.body_id == 7
    # four of the tree's five markers are labeled; marker 1 is missing, marker 2 occluded
    assert [(m.model_id, m.marker_id) for m in frame.labeled_markers] == [
        (7, i) for i in (2, 3, 4, 5)
    ]
    assert [m.occluded for m in frame.labeled_markers] == [True, False, False, False]
    # labeled positions are the markerset's (the markerset lists all five, in label order)
    assert frame.labeled_markers[1].position == frame.marker_sets[0].positions[2]


def test_server_info_fixture() -> None:
    info = nn.decode(fixture("serverinfo_packet_v3.bin"))
    assert info == nn.ServerInfo(
        "Motive", nn.Version(2, 1), V3, 3_312_787, 1511, True, "239.255.42.99"
    )


@pytest.mark.parametrize("name", ["connect_packet_v3.bin", "discovery_packet_v3.bin"])
def test_connect_and_discovery_fixtures(name: str) -> None:
    message = nn.decode(fixture(name))
    assert isinstance(message, nn.Discovery if "discovery" in name else nn.Connect)
    assert (message.client_name, message.client_version, message.natnet_version) == (
        "NatNetLib",
        V3,
        V3,
    )


def test_echo_fixtures() -> None:
    request = nn.decode(fixture("echorequest_packet_v3.bin"))
    response = nn.decode(fixture("echoresponse_packet_v3.bin"))
    assert isinstance(request, nn.EchoRequest) and isinstance(response, nn.EchoResponse)
    assert response.client_stamp == request.client_stamp == 278554190
    assert response.server_stamp == 1416498545924


def test_model_definition_fixture_matches_sampleclient() -> None:
    defs = nn.decode(fixture("modeldef_packet_v3.bin"), V3)
    assert isinstance(defs, nn.ModelDefinitions)
    _check_race_quad(defs)
    assert nn.decode(fixture("requestmodeldef_packet_v3.bin")) == nn.RequestModelDef()


def _check_race_quad(defs: nn.ModelDefinitions) -> None:
    body, markerset, everything = defs.descriptions
    assert isinstance(body, nn.RigidBodyDescription)
    assert (body.name, body.body_id, body.parent_id, body.offset) == ("RaceQuad", 2, -1, (0, 0, 0))
    printed = [(0.16, 0.04, -0.03), (-0.03, 0.04, -0.02), (0.19, -0.03, 0.15)]
    printed += [(-0.07, 0.00, 0.03), (-0.06, -0.03, -0.14)]
    assert [tuple(f"{c:.2f}" for c in p) for p in body.marker_positions] == [
        tuple(f"{c:.2f}" for c in p) for p in printed
    ]
    assert markerset == nn.MarkerSetDescription(
        "RaceQuad", tuple(f"Marker{i}" for i in range(1, 6))
    )
    assert everything == nn.MarkerSetDescription("all", tuple(f"RaceQuad_{i}" for i in range(1, 6)))
    assert defs.body_names() == {2: "RaceQuad"}


@pytest.mark.parametrize("name", sorted(p.name for p in FIXTURES.glob("*.bin")))
def test_every_fixture_reencodes_byte_for_byte(name: str) -> None:
    data = fixture(name)
    message = nn.decode(data, V3)
    if isinstance(message, nn.ServerInfo):  # Motive leaves stack bytes after the name's NUL
        data = data[:4] + data[4:260].split(b"\0", 1)[0].ljust(256, b"\0") + data[260:]
    assert nn.encode(message, V3) == data


# --- the whole captured session against OptiTrack's SampleClient ------------------------------

_FLOAT = r"(-?\d+\.\d+)"
_PATTERNS = {
    "frame": re.compile(r"^FrameID : (\d+)$"),
    "timestamp": re.compile(rf"^Timestamp : {_FLOAT}$"),
    "software": re.compile(rf"^Software latency : {_FLOAT} milliseconds$"),
    "system": re.compile(rf"^System latency : {_FLOAT} milliseconds$"),
    "timecode": re.compile(r"^Timecode : (\S+)$"),
    "others": re.compile(r"^Other Markers \[Count=(\d+)\]$"),
    "other": re.compile(rf"^Other Marker \d+ : {_FLOAT}\t{_FLOAT}\t{_FLOAT}$"),
    "bodies": re.compile(r"^Rigid Bodies \[Count=(\d+)\]$"),
    "body": re.compile(rf"^Rigid Body \[ID=(\d+)  Error={_FLOAT}  Valid=(\d)\]$"),
    "pose": re.compile(r"^\t" + r"\t".join([_FLOAT] * 7) + "$"),
    "skeletons": re.compile(r"^Skeletons \[Count=(\d+)\]$"),
    "markers": re.compile(r"^Labeled Markers \[Count=(\d+)\]$"),
    "marker": re.compile(
        r"^Labeled Marker \[ModelID=(\d+), MarkerID=(\d+), Occluded=(\d), PCSolved=(\d), "
        rf"ModelSolved=(\d)\] \[size={_FLOAT}\] \[pos={_FLOAT},{_FLOAT},{_FLOAT}\]$"
    ),
    "plates": re.compile(r"^Force Plate \[Count=(\d+)\]$"),
    "devices": re.compile(r"^Device \[Count=(\d+)\]$"),
}
_LISTS = {"other": "others", "body": "bodies", "marker": "markers"}


def sampleclient_frames() -> dict[int, dict[str, Any]]:
    """What SampleClient printed per frame (its threads interleave lines; frames stay in order)."""
    frames: dict[int, dict[str, Any]] = {}
    current: dict[str, Any] | None = None
    for line in (FIXTURES / "SampleClient_output.txt").read_text().splitlines():
        for key, pattern in _PATTERNS.items():
            match = pattern.match(line)
            if not match:
                continue
            if key == "frame":
                current = {"other": [], "body": [], "marker": [], "pose": []}
                frames[int(match[1])] = current
            elif current is not None:
                if key in current:
                    current[key].append(match.groups())
                else:
                    current[key] = match.groups()
            break
    return frames


def _f(value: float) -> str:
    """``printf("%.2f")`` as SampleClient's Windows C runtime does it.

    Microsoft's C runtime before 2015 rounds the value's 17-significant-digit decimal, ties away
    from zero: 1356.125 prints as 1356.13 and 1356.17499999999995 (1356.175 to 17 digits) as
    1356.18, where glibc prints 1356.12 and 1356.17.
    """
    return str(Decimal(f"{value:.17g}").quantize(Decimal("0.01"), rounding=ROUND_HALF_UP))


def _printed_like_sampleclient(frame: nn.Frame, clock_hz: int) -> dict[str, Any]:
    """A frame formatted the way SampleClient (NatNet SDK 3.0) prints it."""
    ms = 1000.0 / clock_hz
    tc = frame.timecode
    return {
        "timestamp": (_f(frame.timestamp_s),),
        "software": (_f((frame.stamp_transmit - frame.stamp_data_received) * ms),),
        "system": (_f((frame.stamp_transmit - frame.stamp_camera_mid_exposure) * ms),),
        "timecode": (
            f"{tc >> 24 & 255:02d}:{tc >> 16 & 255:02d}:{tc >> 8 & 255:02d}:{tc & 255:02d}"
            f".{frame.timecode_subframe}",
        ),
        "others": (str(len(frame.other_markers)),),
        "other": [tuple(_f(c) for c in m) for m in frame.other_markers],
        "bodies": (str(len(frame.rigid_bodies)),),
        "body": [
            (str(b.body_id), _f(b.mean_error), str(int(b.tracking_valid)))
            for b in frame.rigid_bodies
        ],
        "pose": [
            tuple(_f(c) for c in (*b.position, *b.orientation_xyzw)) for b in frame.rigid_bodies
        ],
        "skeletons": (str(len(frame.skeletons)),),
        "markers": (str(len(frame.labeled_markers)),),
        "marker": [
            (
                str(m.model_id),
                str(m.marker_id),
                str(int(m.occluded)),
                str(int(m.point_cloud_solved)),
                str(int(m.model_solved)),
                _f(m.size),
                *(_f(c) for c in m.position),
            )
            for m in frame.labeled_markers
        ],
        "plates": (str(len(frame.force_plates)),),
        "devices": (str(len(frame.devices)),),
    }


@pytest.fixture(scope="module")
def traffic() -> list[Any]:
    return list(_load_pcapng().udp_datagrams(FIXTURES / "traffic.pcapng"))


def _decoded(traffic: list[Any]) -> list[tuple[Any, nn.Message]]:
    return [(d, nn.decode(d.payload, V3)) for d in traffic]


def test_every_frame_of_the_capture_decodes_to_what_sampleclient_printed(
    traffic: list[Any],
) -> None:
    decoded = _decoded(traffic)
    frames = [m for _, m in decoded if isinstance(m, nn.Frame)]
    (info,) = {m for d, m in decoded if isinstance(m, nn.ServerInfo) and d.dport != 49465}
    printed = sampleclient_frames()
    assert len(frames) == 518
    assert len(printed) == 251  # SampleClient was stopped before the capture
    numbers = [f.frame_number for f in frames]
    assert numbers == list(range(162734, 162734 + 518))
    compared = 0
    for frame in frames:
        if frame.frame_number in printed:
            expected = printed[frame.frame_number]
            got = _printed_like_sampleclient(frame, info.hires_clock_hz)
            assert {k: got[k] for k in expected} == expected, frame.frame_number
            compared += 1
    assert compared == 251
    # the frames SampleClient did not print are as regular: 120 Hz on both clocks, one body
    for a, b in itertools.pairwise(frames):
        assert b.timestamp_s - a.timestamp_s == pytest.approx(1 / 120, abs=1e-6)
        ticks = b.stamp_camera_mid_exposure - a.stamp_camera_mid_exposure
        assert ticks / info.hires_clock_hz == pytest.approx(1 / 120, abs=2e-4)
        assert [r.body_id for r in b.rigid_bodies] == [2] and b.rigid_bodies[0].tracking_valid
        assert len(b.labeled_markers) == 6
        assert a.stamp_camera_mid_exposure < a.stamp_data_received < a.stamp_transmit


def test_the_captured_session_decodes_sensibly(traffic: list[Any]) -> None:
    decoded = _decoded(traffic)
    by_type: dict[type, list[tuple[Any, nn.Message]]] = {}
    for d, m in decoded:
        by_type.setdefault(type(m), []).append((d, m))
    assert not by_type.get(nn.UnknownMessage)
    # discovery broadcast, then connect: both answered with the same server info
    (discovery,) = by_type[nn.Discovery]
    assert discovery[0].dst == "192.168.0.255"
    infos = [m for _, m in by_type[nn.ServerInfo]]
    assert len(infos) == 2 and infos[0] == infos[1]
    assert (infos[0].app_name, str(infos[0].app_version), str(infos[0].natnet_version)) == (
        "Motive",
        "2.1.0.0",
        "3.0.0.0",
    )
    assert infos[0].hires_clock_hz == 3_312_787  # SampleClient_output: "Mocap Framerate" …
    (defs,) = [m for _, m in by_type[nn.ModelDefinitions]]
    assert isinstance(defs, nn.ModelDefinitions)
    _check_race_quad(defs)
    # the data went to the multicast group; commands were answered in order
    assert {(d.dst, d.dport) for d, _ in by_type[nn.Frame]} == {("239.255.42.99", 1511)}
    commands = [m for d, m in decoded if not isinstance(m, nn.Frame)]
    requests = [m.command for m in commands if isinstance(m, nn.Request)]
    assert requests[1:] == ["FrameRate", "AnalogSamplesPerMocapFrame", "TestRequest"]
    responses = [m for m in commands if isinstance(m, nn.Response)]
    assert responses[1].as_float() == 120.0  # "Mocap Framerate : 120.00"
    assert responses[2].as_int() == 0  # "Analog Samples Per Mocap Frame : 0"
    assert len(by_type[nn.UnrecognizedRequest]) == 1  # the TestRequest
    echoes = [m for _, m in by_type[nn.EchoRequest]]
    answers = [m for _, m in by_type[nn.EchoResponse]]
    assert [e.client_stamp for e in echoes] == [a.client_stamp for a in answers]
    assert all(b.server_stamp > a.server_stamp for a, b in itertools.pairwise(answers))


# --- layouts ------------------------------------------------------------------------------------

REFERENCE = nn.Frame(
    frame_number=7,
    marker_sets=(nn.MarkerSet("ab", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))),),
    other_markers=((0.5, 0.25, 0.125),),
    rigid_bodies=(
        nn.RigidBody(
            3,
            (1.0, 2.0, 3.0),
            (0.0, 0.0, 0.0, 1.0),
            0.5,
            1,
            (
                nn.RigidBodyMarker((1.0, 1.0, 1.0), 11, 0.25),
                nn.RigidBodyMarker((2.0, 2.0, 2.0), 12, 0.5),
            ),
        ),
    ),
    skeletons=(
        nn.Skeleton(9, (nn.RigidBody(65537, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0, 0.0), 0.25),)),
    ),
    assets=(
        nn.Asset(
            4,
            (nn.RigidBody(8, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.125, 1),),
            (nn.LabeledMarker(5, (3.0, 3.0, 3.0), 0.5, 2, 0.25),),
        ),
    ),
    labeled_markers=(
        nn.LabeledMarker.of(3, 1, (1.0, 1.0, 1.0), size=0.25, params=10, residual=0.5),
        nn.LabeledMarker.of(0, 50007, (2.0, 2.0, 2.0), size=0.5, params=18, residual=0.25),
    ),
    force_plates=(nn.AnalogData(1, ((1.0, 2.0, 3.0),)),),
    devices=(nn.AnalogData(2, ((4.0, 5.0, 6.0),)),),
    legacy_timestamp_s=0.5,
    timecode=0x01020304,
    timecode_subframe=5,
    timestamp_s=12.5,
    stamp_camera_mid_exposure=1000,
    stamp_data_received=2000,
    stamp_transmit=3000,
    precision_timestamp_s=77,
    precision_timestamp_frac=88,
    params=3,
)


def as_in(frame: nn.Frame, version: nn.Version) -> nn.Frame:
    """What a version keeps of a frame (what the codec reads back)."""
    lay = nn.layout(version)

    def body(b: nn.RigidBody, markers: bool = lay.rigid_body_markers) -> nn.RigidBody:
        return replace(
            b, params=b.params if lay.rigid_body_params else 1, markers=b.markers if markers else ()
        )

    def marker(m: nn.LabeledMarker) -> nn.LabeledMarker:
        return replace(
            m,
            params=m.params if lay.marker_params else 0,
            residual=m.residual if lay.residual else 0.0,
        )

    ts = frame.timestamp_s
    return replace(
        frame,
        rigid_bodies=tuple(body(b) for b in frame.rigid_bodies),
        skeletons=tuple(replace(s, bones=tuple(body(b) for b in s.bones)) for s in frame.skeletons),
        assets=tuple(
            replace(
                a,
                rigid_bodies=tuple(body(b, False) for b in a.rigid_bodies),
                markers=tuple(marker(m) for m in a.markers),
            )
            for a in frame.assets
        )
        if lay.assets
        else (),
        labeled_markers=tuple(marker(m) for m in frame.labeled_markers),
        force_plates=frame.force_plates if lay.force_plates else (),
        devices=frame.devices if lay.devices else (),
        legacy_timestamp_s=frame.legacy_timestamp_s if lay.latency else 0.0,
        timestamp_s={"none": 0.0, "f32": struct.unpack("<f", struct.pack("<f", ts))[0]}.get(
            lay.timestamp, ts
        ),
        stamp_camera_mid_exposure=frame.stamp_camera_mid_exposure if lay.hires_stamps else 0,
        stamp_data_received=frame.stamp_data_received if lay.hires_stamps else 0,
        stamp_transmit=frame.stamp_transmit if lay.hires_stamps else 0,
        precision_timestamp_s=frame.precision_timestamp_s if lay.precision_stamp else 0,
        precision_timestamp_frac=frame.precision_timestamp_frac if lay.precision_stamp else 0,
        params=frame.params if lay.frame_params else 0,
    )


def expected_payload_bytes(v: nn.Version) -> int:
    """REFERENCE's payload size in version v, counted from the SDK's layout, field by field."""
    mm = (v.major, v.minor)
    size = 4 if mm >= (4, 1) else 0  # byte size after each section count
    body = 4 + 12 + 16 + (4 + 2 * 12 + 2 * 4 + 2 * 4 if mm < (3, 0) else 0) + 4
    body += 2 if mm >= (2, 6) else 0
    bone = 4 + 12 + 16 + (4 if mm < (3, 0) else 0) + 4 + (2 if mm >= (2, 6) else 0)
    marker = 4 + 12 + 4 + (2 if mm >= (2, 6) else 0) + (4 if mm >= (3, 0) else 0)
    n = 4  # frame number
    n += 4 + size + 3 + 4 + 2 * 12  # marker sets
    n += 4 + size + 12  # other markers
    n += 4 + size + body  # rigid bodies
    n += 4 + size + 4 + 4 + bone  # skeletons
    n += (4 + size + 4 + 4 + 38 + 4 + 26) if mm >= (4, 1) else 0  # assets
    n += 4 + size + 2 * marker  # labeled markers
    analog = 4 + size + 4 + 4 + 4 + 3 * 4
    n += analog if mm >= (2, 9) else 0  # force plates
    n += analog if mm >= (3, 0) else 0  # devices (2.11+)
    n += 4 if mm < (3, 0) else 0  # latency
    n += 8  # timecode, subframe
    n += 0 if mm < (2, 6) else 4 if mm < (2, 7) else 8  # timestamp
    n += 24 if mm >= (3, 0) else 0  # hi-res stamps
    n += 8 if mm >= (4, 1) else 0  # precision timestamp
    n += 2 if mm >= (2, 6) else 0  # params
    return n + 4  # end of data


@pytest.mark.parametrize("version", VERSIONS, ids=str)
def test_layout_sizes_and_round_trip_of_every_version(version: nn.Version) -> None:
    datagram = nn.encode(REFERENCE, version)
    assert len(datagram) - 4 == expected_payload_bytes(version)
    assert nn.decode(datagram, version) == as_in(REFERENCE, version)


def test_a_frame_read_with_the_wrong_version_is_malformed_not_garbage() -> None:
    for written in (nn.Version(2, 5), nn.Version(3), nn.Version(4, 1)):
        for read in (nn.Version(2, 9), nn.Version(3), nn.Version(4, 1)):
            if (written.major, written.minor) != (read.major, read.minor):
                with pytest.raises(nn.MalformedPacketError):
                    nn.decode(nn.encode(REFERENCE, written), read)


def test_section_sizes_of_41_are_checked() -> None:
    datagram = bytearray(nn.encode(REFERENCE, nn.Version(4, 1)))
    # the marker set section: count at payload byte 4, its byte size right after
    assert struct.unpack_from("<iI", datagram, 8) == (1, 3 + 4 + 24)
    struct.pack_into("<I", datagram, 12, 3 + 4 + 24 + 1)
    with pytest.raises(nn.MalformedPacketError, match="marker set section declares 32 bytes"):
        nn.decode(bytes(datagram), nn.Version(4, 1))


@pytest.mark.parametrize("version", ["2.4", "4.2", "5.0", "0.0", "3.9"])
def test_unknown_versions_are_a_clear_error(version: str) -> None:
    with pytest.raises(
        nn.UnknownVersionError, match=rf"NatNet {re.escape(version)}\.0\.0 is not a version"
    ):
        nn.decode(fixture("mocapframe_packet_v3.bin"), nn.Version.of(version))
    with pytest.raises(nn.UnknownVersionError):
        nn.encode(REFERENCE, nn.Version.of(version))


def test_frames_need_a_version_and_other_messages_do_not() -> None:
    with pytest.raises(nn.NatNetError, match="needs the server's NatNet version"):
        nn.decode(fixture("mocapframe_packet_v3.bin"))
    assert isinstance(nn.decode(fixture("serverinfo_packet_v3.bin")), nn.ServerInfo)


def test_truncated_oversized_and_undersized_packets_are_malformed() -> None:
    frame = fixture("mocapframe_packet_v3.bin")
    with pytest.raises(nn.MalformedPacketError, match="truncated, header says 332 payload bytes"):
        nn.decode(frame[:-1], V3)
    with pytest.raises(nn.MalformedPacketError, match="oversized, 1 bytes after"):
        nn.decode(frame + b"\0", V3)
    with pytest.raises(nn.MalformedPacketError, match="shorter than the 4-byte header"):
        nn.decode(b"\x07\x00")
    with pytest.raises(nn.MalformedPacketError, match="server info: undersized"):
        nn.decode(nn.encode_packet(nn.MessageId.SERVERINFO, b"Motive\0"))
    with pytest.raises(nn.MalformedPacketError, match="echo request: undersized"):
        nn.decode(nn.encode_packet(nn.MessageId.ECHO_REQUEST, b"\1\2\3"))
    body = frame[4:-10]  # a frame cut inside its stamps, with a header that agrees
    with pytest.raises(nn.MalformedPacketError, match="truncated, 8 more bytes needed"):
        nn.decode(nn.encode_packet(7, body), V3)
    # the NatNet 4 SDK's Python client pads empty requests with a NUL: accepted when not strict
    padded = nn.encode(nn.KeepAlive()) + b"\0"
    assert nn.decode(padded, strict=False) == nn.KeepAlive()


def test_huge_counts_are_rejected_before_allocating() -> None:
    payload = struct.pack("<Ii", 1, 2**31 - 1)  # a frame claiming 2^31 marker sets
    with pytest.raises(nn.MalformedPacketError, match="marker set count 2147483647 does not fit"):
        nn.decode(nn.encode_packet(7, payload), V3)


def test_server_info_of_natnet_2_has_no_connection_fields() -> None:
    info = nn.ServerInfo("Motive", nn.Version(1, 9), nn.Version(2, 9), has_connection_info=False)
    datagram = nn.encode(info)
    assert len(datagram) == 4 + 264
    assert nn.decode(datagram) == info


def test_connect_of_natnet_4_carries_the_bitstream_request() -> None:
    connect = nn.Connect("lbds", nn.Version(0, 1), nn.Version(4, 1), nn.Version(4, 1), True)
    assert nn.decode(nn.encode(connect)) == connect
    assert len(nn.encode(nn.Connect())) == 4 + 264  # as NatNetLib 3.0 sends it


def test_oversized_frames_cannot_be_encoded() -> None:
    big = nn.Frame(1, other_markers=((0.0, 0.0, 0.0),) * 6000)
    with pytest.raises(ValueError, match="at most 65535"):
        nn.encode(big, V3)


def test_packet_decoder_counts_and_never_raises(caplog: pytest.LogCaptureFixture) -> None:
    decoder = nn.PacketDecoder(V3, name="mocap")
    assert isinstance(decoder.decode(fixture("mocapframe_packet_v3.bin")), nn.Frame)
    assert decoder.decode(b"garbage", source="10.0.0.1:5") is None
    assert decoder.decode(fixture("mocapframe_packet_v3.bin")[:-3]) is None
    assert decoder.malformed == 2
    assert "mocap: malformed NatNet datagram from 10.0.0.1:5" in caplog.text


# --- model definitions --------------------------------------------------------------------------


def _defs() -> nn.ModelDefinitions:
    return nn.ModelDefinitions(
        (
            nn.MarkerSetDescription("body", ("Marker1", "Marker2")),
            nn.RigidBodyDescription(
                "body",
                5,
                -1,
                (0.0, 0.5, 0.0),
                ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
                (0, 7),
                ("a", "b"),
            ),
            nn.SkeletonDescription("man", 1, (nn.RigidBodyDescription("hip", 65537, -1),)),
        )
    )


@pytest.mark.parametrize(
    "version", [nn.Version(2, 5), nn.Version(3), nn.Version(4, 0), nn.Version(4, 1)], ids=str
)
def test_model_definitions_round_trip(version: nn.Version) -> None:
    defs = _defs()
    got = nn.decode(nn.encode(defs, version), version)
    assert isinstance(got, nn.ModelDefinitions)
    lay = nn.layout(version)
    body = defs.rigid_bodies[0]
    if not lay.description_markers:
        body = replace(body, marker_positions=(), marker_labels=(), marker_names=())
    elif not lay.description_marker_names:
        body = replace(body, marker_names=())
    assert got.rigid_bodies[0] == body
    assert got.descriptions[0] == defs.descriptions[0]
    assert got.body_names() == {5: "body"}


def test_model_definitions_of_41_skip_unknown_descriptions_by_their_size() -> None:
    defs = nn.ModelDefinitions((nn.OpaqueDescription(6, b"asset bytes"), *_defs().descriptions))
    got = nn.decode(nn.encode(defs, nn.Version(4, 1)), nn.Version(4, 1))
    assert isinstance(got, nn.ModelDefinitions) and got.descriptions[0] == defs.descriptions[0]
    with pytest.raises(nn.MalformedPacketError, match="unknown description type 6"):
        nn.decode(nn.encode(defs, V3), V3)


def _cstrs(*texts: str) -> bytes:
    return b"".join(text.encode() + b"\0" for text in texts)


# Descriptions lbds does not use, as NatNet below 4.1 sends them (kind, then the body it skips).
_PLATE = struct.pack("<ii", 3, 1) + _cstrs("SN1") + bytes(4 * 161 + 8)
_PLATE += struct.pack("<i", 2) + _cstrs("Fx", "Fy")
_DEVICE = struct.pack("<ii", 4, 2) + _cstrs("daq", "SN2") + bytes(8) + struct.pack("<i", 1)
_DEVICE += _cstrs("ch1")
_CAMERA = struct.pack("<i", 5) + _cstrs("cam") + bytes(28)


@pytest.mark.parametrize("version", [nn.Version(2, 5), V3, nn.Version(4, 0)], ids=str)
def test_model_definitions_below_41_skip_force_plates_devices_and_cameras(
    version: nn.Version,
) -> None:
    defs = _defs()
    payload = nn.encode(defs, version)[4:]
    count = struct.unpack_from("<i", payload)[0]
    payload = struct.pack("<i", count + 3) + payload[4:] + _PLATE + _DEVICE + _CAMERA
    got = nn.decode(nn.encode_packet(nn.MessageId.MODELDEF, payload), version)
    assert isinstance(got, nn.ModelDefinitions)
    assert got.descriptions[count:] == tuple(
        nn.OpaqueDescription(raw[0], raw[4:]) for raw in (_PLATE, _DEVICE, _CAMERA)
    )
    assert nn.encode(got, version)[4:] == payload
    for cut in range(len(payload) - len(_PLATE + _DEVICE + _CAMERA), len(payload)):
        with pytest.raises(nn.MalformedPacketError):
            nn.decode(nn.encode_packet(nn.MessageId.MODELDEF, payload[:cut]), version)


# --- the package --------------------------------------------------------------------------------


def _imported(tree: ast.AST) -> set[str]:
    """The top-level packages a module imports."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return {name.split(".")[0] for name in names}


def test_the_package_offers_its_api_and_its_codecs_do_no_io() -> None:
    for name in nn.__all__:
        assert hasattr(nn, name), name
    for module, name in (("decoding", "decode"), ("encoding", "encode"), ("layouts", "layout")):
        assert getattr(nn, name) is getattr(sys.modules[f"lbds.acquire.natnet.{module}"], name)
    sources = sorted(Path(nn.__file__ or "").parent.glob("*.py"))
    assert len(sources) == 7
    for source in sources:
        text = source.read_text()
        tree = ast.parse(text)
        assert not _imported(tree) & {"socket", "select", "os", "io", "pathlib", "asyncio"}
        calls = {
            node.func.id
            for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        }
        assert "open" not in calls, source.name
        assert len(text.splitlines()) < 700, source.name


def test_a_layout_is_computed_once_a_version() -> None:
    lay = nn.layout(V3)
    assert nn.layout("3.0") is lay and nn.layout((3, 0, 0, 0)) is lay
    assert lay.rigid_body_bytes == 4 + 12 + 16 + 4 + 2
    assert lay.labeled_marker_bytes == 4 + 12 + 4 + 2 + 4
    assert [f.name for f in nn.layout((2, 5)).frame_tail] == [
        "legacy_timestamp_s",
        "timecode",
        "timecode_subframe",
    ]
    assert nn.layout((4, 1)).frame_sections[-4:] == (
        "assets",
        "labeled_markers",
        "force_plates",
        "devices",
    )


# --- property tests -----------------------------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(f32, f32, f32)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
names = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=12)


def bodies(lay: nn.Layout, *, markers: bool) -> st.SearchStrategy[nn.RigidBody]:
    marker = st.builds(nn.RigidBodyMarker, vec3, i32, f32)
    return st.builds(
        nn.RigidBody,
        i32,
        vec3,
        st.tuples(f32, f32, f32, f32),
        f32,
        u16 if lay.rigid_body_params else st.just(1),
        st.lists(marker, max_size=3).map(tuple) if markers else st.just(()),
    )


def labeled(lay: nn.Layout) -> st.SearchStrategy[nn.LabeledMarker]:
    return st.builds(
        nn.LabeledMarker,
        u32,
        vec3,
        f32,
        u16 if lay.marker_params else st.just(0),
        f32 if lay.residual else st.just(0.0),
    )


@st.composite
def frames(draw: st.DrawFn, version: nn.Version) -> nn.Frame:
    lay = nn.layout(version)
    body = bodies(lay, markers=lay.rigid_body_markers)
    channels = st.lists(st.lists(f32, max_size=3).map(tuple), max_size=3).map(tuple)
    analog = st.lists(st.builds(nn.AnalogData, i32, channels), max_size=2).map(tuple)
    marker_sets = st.lists(
        st.builds(nn.MarkerSet, names, st.lists(vec3, max_size=3).map(tuple)), max_size=3
    )
    skeletons = st.lists(
        st.builds(nn.Skeleton, i32, st.lists(body, max_size=3).map(tuple)), max_size=2
    )
    asset = st.builds(
        nn.Asset,
        i32,
        st.lists(bodies(lay, markers=False), max_size=3).map(tuple),
        st.lists(labeled(lay), max_size=3).map(tuple),
    )
    timestamp = {"none": st.just(0.0), "f32": f32}.get(lay.timestamp, st.floats(allow_nan=False))
    hires = (u64, u64, u64) if lay.hires_stamps else (st.just(0),) * 3
    precision = (u32, u32) if lay.precision_stamp else (st.just(0),) * 2
    return nn.Frame(
        frame_number=draw(u32),
        marker_sets=tuple(draw(marker_sets)),
        other_markers=tuple(draw(st.lists(vec3, max_size=3))),
        rigid_bodies=tuple(draw(st.lists(body, max_size=3))),
        skeletons=tuple(draw(skeletons)),
        assets=tuple(draw(st.lists(asset, max_size=2))) if lay.assets else (),
        labeled_markers=tuple(draw(st.lists(labeled(lay), max_size=5))),
        force_plates=draw(analog) if lay.force_plates else (),
        devices=draw(analog) if lay.devices else (),
        legacy_timestamp_s=draw(f32) if lay.latency else 0.0,
        timecode=draw(u32),
        timecode_subframe=draw(u32),
        timestamp_s=draw(timestamp),
        stamp_camera_mid_exposure=draw(hires[0]),
        stamp_data_received=draw(hires[1]),
        stamp_transmit=draw(hires[2]),
        precision_timestamp_s=draw(precision[0]),
        precision_timestamp_frac=draw(precision[1]),
        params=draw(u16) if lay.frame_params else 0,
    )


versions = st.sampled_from(VERSIONS)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.data())
def test_frames_round_trip_in_every_version(data: st.DataObject) -> None:
    version = data.draw(versions)
    frame = data.draw(frames(version))
    assert nn.decode(nn.encode(frame, version), version) == frame


@FUZZ
@given(st.binary(max_size=600), versions)
def test_random_bytes_never_raise_anything_but_natnet_errors(
    data: bytes, version: nn.Version
) -> None:
    for datagram in (data, nn.encode_packet(7, data[:0xFFFF]), nn.encode_packet(5, data[:0xFFFF])):
        with contextlib.suppress(nn.NatNetError):
            nn.decode(datagram, version)
    decoder = nn.PacketDecoder(version)
    decoder.decode(data)  # never raises


@FUZZ
@given(st.data())
def test_truncated_and_corrupted_frames_never_raise_anything_but_natnet_errors(
    data: st.DataObject,
) -> None:
    version = data.draw(versions)
    payload = nn.encode(data.draw(frames(version)), version)[4:]
    cut = data.draw(st.integers(0, len(payload)))
    flips = data.draw(
        st.lists(
            st.tuples(st.integers(0, max(len(payload) - 1, 0)), st.integers(0, 255)), max_size=4
        )
    )
    corrupted = bytearray(payload)
    for at, value in flips:
        if corrupted:
            corrupted[at] = value
    for body in (payload[:cut], bytes(corrupted)):
        try:
            result = nn.decode(nn.encode_packet(7, body), version)
        except nn.NatNetError:
            continue
        assert isinstance(result, nn.Frame)
    with pytest.raises(nn.MalformedPacketError):  # a cut datagram always fails the header check
        nn.decode(nn.encode_packet(7, payload)[: 4 + cut - 1] if cut else b"\7", version)
