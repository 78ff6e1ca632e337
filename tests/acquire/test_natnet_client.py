"""The natnet backend against the emulated Motive server, over UDP on 127.0.0.1."""

import select
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from lbds.acquire import natnet as nn
from lbds.acquire.device import Sample, create, host_now_ns
from lbds.acquire.natnet_client import NatNetClient, topic_token
from lbds.acquire.natnet_server import NatNetServer
from lbds.acquire.virtual_rig.clocks import Latency
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.sensors import MocapModel, SensorSamples, simulate_mocap
from lbds.schemas import topics
from lbds.schemas.clock import ClockMap
from lbds.schemas.errors import ConfigError, DeviceError

MODEL = MocapModel(loss=0.0)
CLOCK_HZ = 3_312_787


@pytest.fixture(scope="module")
def frames() -> SensorSamples:
    """1 s of every mocap frame of a SensoRHex walk (the server drops its own)."""
    samples, truth = simulate_mocap(
        WalkingRobot(0.22, 1.0, seed=5),
        ClockMap(rate=1.0, offset_s=-250.0),
        Latency(min_s=0.00015, jitter_s=0.0002),
        np.random.default_rng(11),
        model=MODEL,
    )
    assert truth["frames_dropped"] == 0
    return samples


def head(samples: SensorSamples, n: int) -> SensorSamples:
    return SensorSamples(
        samples.host_s[:n],
        samples.device_s[:n],
        samples.clock,
        {k: v[:n] for k, v in samples.fields.items()},
    )


@pytest.fixture
def serve(frames: SensorSamples) -> Iterator[Any]:
    servers: list[NatNetServer] = []

    def start(samples: SensorSamples | None = None, **options: Any) -> NatNetServer:
        options = {"command_port": 0, "data_port": 0, **options}
        server = NatNetServer(frames if samples is None else samples, model=MODEL, **options)
        servers.append(server.start())
        return server

    yield start
    for server in servers:
        server.stop()


def client_of(server: NatNetServer, **settings: Any) -> NatNetClient:
    config = {
        "server": "127.0.0.1",
        "local": "127.0.0.1",
        "command_port": server.command_port,
        "data_port": server.data_port,
        **settings,
    }
    return NatNetClient("mocap", config)


def record(
    client: NatNetClient, server: NatNetServer, *, after_s: float = 0.15
) -> list[tuple[int, int, list[Sample]]]:
    """Read until the server has streamed everything (and a little longer).

    Returns:
        per read: host time before it, host time after it, its samples.
    """
    reads = []
    end: float | None = None
    while end is None or time.monotonic() < end:
        before = host_now_ns()
        batch = client.read(0.05)
        reads.append((before, host_now_ns(), batch))
        if end is None and server.done.is_set():
            end = time.monotonic() + after_s
    return reads


def frame_samples(reads: list[tuple[int, int, list[Sample]]]) -> list[Sample]:
    return [s for _, _, batch in reads for s in batch if s.topic == topics.MOCAP_FRAME]


def eventually(condition: Any, timeout_s: float = 1.0) -> bool:
    """Whether ``condition()`` comes true within the timeout (the server runs in threads)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def interior(lost: list[int], sent: list[int]) -> int:
    """Dropped frames a receiver can notice: those between the first and last it got."""
    return sum(sent[0] < n < sent[-1] for n in lost)


# --- opening ------------------------------------------------------------------------------------


def test_open_learns_the_server_its_clock_and_the_rigid_bodies(serve: Any) -> None:
    server = serve()
    client = client_of(server)
    client.open()
    try:
        described = client.describe()
        assert described["server_app"] == "Motive"
        assert described["server_version"] == "2.1.0.0"
        assert described["natnet_version"] == "3.0.0.0"
        assert described["hires_clock_hz"] == CLOCK_HZ
        assert described["transport"] == "unicast"
        assert described["server_data_port"] == server.data_port
        (body,) = described["rigid_bodies"]
        assert (body["id"], body["name"]) == (MODEL.body_id, MODEL.body_name)
        assert len(body["marker_offsets_m"]) == 11
        assert described["receive_buffer_bytes"] > 0
        assert described["kernel_timestamps"] is True
        assert len(server.clients) == 1
    finally:
        client.close()
        client.close()  # twice is fine
    assert eventually(lambda: server.clients == [])  # the client said NAT_DISCONNECT
    client.open()  # the recorder reopens a device that vanished
    assert client.describe()["hires_clock_hz"] == CLOCK_HZ and len(server.clients) == 1
    client.close()


def test_the_backend_is_registered_as_natnet() -> None:
    device = create("mocap", {"backend": "natnet", "server": "127.0.0.1"})
    assert isinstance(device, NatNetClient)
    described = device.describe()  # before opening: the settings
    assert (described["transport"], described["data_port"]) == ("unicast", 1511)


# --- streaming ----------------------------------------------------------------------------------


def test_a_lossy_unicast_stream_is_received_and_its_losses_counted(
    serve: Any, frames: SensorSamples
) -> None:
    server = serve(loss=0.1, seed=4)
    client = client_of(server, keepalive_s=0.2)
    client.open()
    try:
        reads = record(client, server)
    finally:
        client.close()
    got = frame_samples(reads)
    assert server.dropped > 3
    assert len(got) == server.sent == client.counters.samples
    assert [s.sequence for s in got] == server.sent_frame_numbers
    assert client.counters.device_lost == interior(
        server.dropped_frame_numbers, server.sent_frame_numbers
    )
    assert client.counters.malformed == 0
    assert server.keepalives >= 4  # every 0.2 s for about a second

    # every frame has its pose on the body's topic, with the same stamps
    poses = [s for _, _, batch in reads for s in batch if s.topic != topics.MOCAP_FRAME]
    assert {s.topic.name for s in poses} == {f"/mocap/{MODEL.body_name}/pose"}
    assert [(s.host_ns, s.device_ns, s.sequence) for s in poses] == [
        (s.host_ns, s.device_ns, s.sequence) for s in got
    ]

    # the messages carry what the rig simulated (float32 on the wire)
    f = frames.fields
    index = {int(n): i for i, n in enumerate(f["frame_number"])}
    for sample in got:
        i = index[sample.sequence]
        msg = sample.message
        assert msg["natnet_version"] == "3.0.0.0" and msg["hires_clock_hz"] == CLOCK_HZ
        assert msg["stamp_camera_mid_exposure"] == int(f["stamp_camera_mid_exposure"][i])
        assert sample.device_ns == round(int(f["stamp_camera_mid_exposure"][i]) * 1e9 / CLOCK_HZ)
        (body,) = msg["rigid_bodies"]
        assert body["name"] == MODEL.body_name and body["tracking_valid"]
        position = [body["position"][k] for k in "xyz"]
        assert position == pytest.approx(f["position"][i], abs=1e-6)
        markers = msg["labeled_markers"]
        assert [(m["model_id"], m["marker_id"]) for m in markers] == [
            (MODEL.body_id, j) for j in range(1, 12)
        ]


def test_datagrams_the_kernel_drops_from_a_full_buffer_are_the_recorders_loss(
    serve: Any, frames: SensorSamples
) -> None:
    server = serve()  # loses nothing itself
    client = client_of(server, receive_buffer_bytes=1)  # the kernel's minimum: a few datagrams
    client.open()
    try:
        assert client.describe()["kernel_drop_count"] is True
        assert client.counters.host_drops == "SO_RXQ_OVFL"
        time.sleep(0.4)  # a recorder that does not drain its socket: about 48 frames arrive
        reads = record(client, server)
    finally:
        client.close()
    got = [s.sequence for s in frame_samples(reads)]
    missing = sorted(set(server.sent_frame_numbers) - set(got))
    assert server.dropped == 0 and len(missing) > 30
    # every frame-number gap is booked as the kernel's drop, none as the device's
    assert client.counters.kernel_dropped == interior(missing, server.sent_frame_numbers)
    assert client.counters.device_lost == 0
    assert client.counters.samples == len(got)


def test_host_stamps_are_kernel_receive_times(serve: Any, frames: SensorSamples) -> None:
    server = serve()
    client = client_of(server)
    previous_start = host_now_ns()
    client.open()
    try:
        reads = record(client, server, after_s=0.05)
    finally:
        client.close()
    stamps = []
    for before, after, batch in reads:
        for sample in batch:
            # arrived after the previous read began draining the socket (a frame landing while
            # that read decoded what it had drained waits for this one), before this one returned
            assert previous_start <= sample.host_ns <= after
            stamps.append(sample.host_ns)
        previous_start = before
    assert stamps == sorted(stamps)
    got = frame_samples(reads)
    assert len(got) == len(frames) == server.sent
    # the server paces frames on the mocap clock; the kernel stamps show the same spacing
    mid = frames.fields["stamp_camera_mid_exposure"]
    span_s = (int(mid[-1]) - int(mid[0])) / CLOCK_HZ
    assert (got[-1].host_ns - got[0].host_ns) / 1e9 == pytest.approx(span_s, abs=0.02)


@pytest.mark.parametrize("version", [(2, 5), (2, 9), (4, 1)], ids=lambda v: f"{v[0]}.{v[1]}")
def test_other_natnet_versions_stream_too(
    serve: Any, frames: SensorSamples, version: tuple[int, int]
) -> None:
    short = head(frames, 24)
    server = serve(short, natnet_version=version)
    client = client_of(server)
    client.open()
    try:
        got = frame_samples(record(client, server, after_s=0.05))
    finally:
        client.close()
    assert [s.sequence for s in got] == server.sent_frame_numbers
    assert len(got) == 24
    first = got[0].message
    assert first["natnet_version"] == f"{version[0]}.{version[1]}.0.0"
    if version == (2, 5):  # no clock, no timestamp: publish time is the host time
        assert got[0].device_ns == got[0].host_ns
        assert first["hires_clock_hz"] == 0
    elif version == (2, 9):  # Motive's software timestamp
        assert got[0].device_ns == round(float(short.fields["timestamp_s"][0]) * 1e9)
        assert first["stamp_camera_mid_exposure"] == 0
    else:
        assert first["stamp_camera_mid_exposure"] == int(
            short.fields["stamp_camera_mid_exposure"][0]
        )
        assert first["hires_clock_hz"] == CLOCK_HZ


def test_multicast_stream(serve: Any, frames: SensorSamples) -> None:
    if not _loopback_multicast_works():
        pytest.skip("this machine does not loop multicast back on 127.0.0.1 (no route/IGMP)")
    group = "239.255.42.99"
    server = serve(head(frames, 36), multicast=group)
    client = client_of(server, multicast=group)
    client.open()
    try:
        assert client.describe()["transport"] == f"multicast {group}"
        got = frame_samples(record(client, server, after_s=0.05))
    finally:
        client.close()
    assert len(got) == server.sent == 36
    assert server.keepalives == 0  # multicast clients need none


def _loopback_multicast_works() -> bool:
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        try:
            rx.bind(("", 0))
            membership = socket.inet_aton("239.255.42.99") + socket.inet_aton("127.0.0.1")
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            tx.sendto(b"probe", ("239.255.42.99", rx.getsockname()[1]))
        except OSError:
            return False
        return bool(select.select([rx], [], [], 0.5)[0])


def test_body_names_from_the_rig_file_override_the_model(serve: Any, frames: SensorSamples) -> None:
    server = serve(head(frames, 6))
    client = client_of(server, body_names={MODEL.body_id: "robot body 2"})
    client.open()
    try:
        reads = record(client, server, after_s=0.05)
    finally:
        client.close()
    names = {s.topic.name for _, _, batch in reads for s in batch}
    assert names == {"/mocap/frame", "/mocap/robot_body_2/pose"}
    assert frame_samples(reads)[0].message["rigid_bodies"][0]["name"] == "robot body 2"
    assert topic_token("2 hex", 4) == "body_2_hex" and topic_token("??", 4) == "body_4"


# --- what goes wrong ----------------------------------------------------------------------------


def test_garbage_on_the_data_port_is_counted_not_fatal(serve: Any, frames: SensorSamples) -> None:
    server = serve(head(frames, 48))
    client = client_of(server)
    client.open()
    garbage = [
        b"",
        b"\x07",
        bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8)),
        nn.encode_packet(7, b"\x01\x00\x00\x00\xff\xff\xff\x7f"),  # 2^31 marker sets
        nn.encode(server.frame(0), (4, 1)),  # a frame in another version
        nn.encode(server.frame(0), (3, 0)) + b"\0\0",  # oversized
        nn.encode(server.frame(0), (3, 0))[:-9],  # truncated
        nn.encode(server.server_info()),  # not a frame
    ]
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
            for datagram in garbage:
                intruder.sendto(datagram, ("127.0.0.1", server.data_port))
        reads = record(client, server, after_s=0.05)
    finally:
        client.close()
    assert client.counters.malformed == len(garbage)
    assert len(frame_samples(reads)) == server.sent == 48


def test_a_silent_server_is_a_device_error_after_2_s(serve: Any, frames: SensorSamples) -> None:
    server = serve(head(frames, 12))
    client = client_of(server)
    client.open()
    last_frame = time.monotonic()
    try:
        with pytest.raises(
            DeviceError, match=r"mocap: no NatNet frames from 127\.0\.0\.1 for 2\.0 s"
        ):
            while time.monotonic() - last_frame < 5.0:
                if client.read(0.1):
                    last_frame = time.monotonic()
    finally:
        client.close()
    assert 2.0 <= time.monotonic() - last_frame < 2.4
    assert client.counters.samples == 12


def test_no_server_is_a_device_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = {"server": "127.0.0.1", "local": "127.0.0.1", "command_port": port}
    client = NatNetClient("mocap", {**config, "data_port": port, "reply_timeout_s": 0.1})
    start = time.monotonic()
    with pytest.raises(DeviceError, match=r"mocap: no answer from NatNet server 127\.0\.0\.1"):
        client.open()
    assert time.monotonic() - start < 1.0
    with pytest.raises(DeviceError, match="not open"):
        client.read(0.01)


class FakeMotive:
    """A command port that answers every datagram with one fixed SERVERINFO."""

    def __init__(self, info: nn.ServerInfo) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.reply = nn.encode(info)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            if select.select([self.sock], [], [], 0.05)[0]:
                _, source = self.sock.recvfrom(2048)
                self.sock.sendto(self.reply, source)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.sock.close()


def test_a_server_of_an_unknown_natnet_version_is_a_clear_error() -> None:
    motive = FakeMotive(nn.ServerInfo("Motive", nn.Version(9, 0), nn.Version(9, 9), CLOCK_HZ))
    try:
        client = NatNetClient(
            "mocap", {"server": "127.0.0.1", "local": "127.0.0.1", "command_port": motive.port}
        )
        with pytest.raises(
            DeviceError, match=r"mocap: Motive 9\.0\.0\.0: NatNet 9\.9\.0\.0 is not a version lbds"
        ):
            client.open()
        assert client.counters.malformed == 1
    finally:
        motive.close()


@pytest.mark.parametrize(
    ("config", "complaint"),
    [
        ({}, "needs 'server:'"),
        ({"server": "motive.local"}, "not an IPv4 address"),
        ({"server": "10.0.0.2", "multicast": "10.0.0.3"}, "not a multicast group"),
        ({"server": "10.0.0.2", "data_port": 70000}, "data_port must be a UDP port"),
        ({"server": "10.0.0.2", "keepalive_s": 0}, "keepalive_s must be > 0"),
        ({"server": "10.0.0.2", "body_names": ["a"]}, "body_names must map"),
        ({"server": "10.0.0.2", "multicast_group": "239.255.42.99"}, "unknown setting"),
    ],
)
def test_config_errors_name_the_setting(config: dict[str, Any], complaint: str) -> None:
    with pytest.raises(ConfigError, match=complaint):
        NatNetClient("mocap", config)


# --- the server's command port ------------------------------------------------------------------


def test_the_server_answers_commands_like_motive(serve: Any, frames: SensorSamples) -> None:
    server = serve(head(frames, 2), stream_on_connect=False)
    server.wait_done(2.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(1.0)

        def ask(datagram: bytes) -> nn.Message:
            sock.sendto(datagram, ("127.0.0.1", server.command_port))
            return nn.decode(sock.recv(65535), server.version)

        first = ask(nn.encode(nn.EchoRequest(12345)))
        second = ask(nn.encode(nn.EchoRequest(12346)))
        assert isinstance(first, nn.EchoResponse) and isinstance(second, nn.EchoResponse)
        assert first.client_stamp == 12345 and second.server_stamp > first.server_stamp
        assert ask(nn.encode(nn.Request("TestRequest"))) == nn.UnrecognizedRequest()
        assert ask(nn.encode_packet(57, b"?")) == nn.UnrecognizedRequest()
        rate = ask(nn.encode(nn.Request("FrameRate")))
        assert isinstance(rate, nn.Response) and rate.as_float() == 120.0
        frame = ask(nn.encode(nn.RequestFrameOfData()))
        assert isinstance(frame, nn.Frame)
        assert frame.frame_number == int(frames.fields["frame_number"][1])
        # the NatNet 4 SDK's Python client pads its empty requests with a NUL
        defs = ask(nn.encode(nn.RequestModelDef()) + b"\0")
        assert isinstance(defs, nn.ModelDefinitions)
        assert defs.body_names() == {MODEL.body_id: MODEL.body_name}
        discovery = ask(nn.encode(nn.Discovery("NatNetLib")))
        assert isinstance(discovery, nn.ServerInfo) and discovery.hires_clock_hz == CLOCK_HZ
        sock.sendto(b"\x00", ("127.0.0.1", server.command_port))
    assert eventually(lambda: server.malformed == 1)
    assert server.unheard == 2 and server.sent == 0  # it streamed before anyone connected


def test_server_options_are_checked(frames: SensorSamples) -> None:
    with pytest.raises(ConfigError, match=r"loss 1\.5"):
        NatNetServer(frames, loss=1.5)
    with pytest.raises(ConfigError, match=r"NatNet 9\.1\.0\.0 is not a version"):
        NatNetServer(frames, natnet_version=(9, 1))
    with pytest.raises(ConfigError, match="not a multicast group"):
        NatNetServer(frames, multicast="10.1.1.1")
    partial = SensorSamples(frames.host_s, frames.device_s, frames.clock, {})
    with pytest.raises(ConfigError, match="lack frame_number"):
        NatNetServer(partial)
