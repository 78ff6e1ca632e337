"""An emulated OptiTrack Motive server: NatNet over UDP on this machine, fed by the virtual rig.

It answers the command port like Motive (NAT_CONNECT → SERVERINFO, REQUEST_MODELDEF → MODELDEF,
echo requests, keep-alives, "FrameRate"; anything else → message 100, "unrecognized request") and
streams the virtual rig's mocap frames in real time: frame k leaves at the stream start plus
``(mid_exposure_k - mid_exposure_0) / clock``, to every connected client (unicast: to the address
its NAT_CONNECT came from, at the data port) or to a multicast group. It drops frames on purpose
with a Gilbert burst process, as a congested network would, and counts what it sent and dropped,
so that a test can check a client's loss accounting exactly. :meth:`NatNetServer.restart` quits
and restarts it on the same ports (Motive restarted, the cameras running on): it forgets its
clients, and the frames due meanwhile count as ``unheard``.

Used by ``lbds emulate`` and by the tests (ports 0 pick free ones, so tests run in parallel).
"""

import ipaddress
import logging
import select
import socket
import threading
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Self

import numpy as np

from lbds.acquire import natnet as nn
from lbds.acquire.virtual_rig.sensors import (
    MocapModel,
    SensorSamples,
    burst_losses,  # the virtual rig's own Gilbert loss process
    marker_layout,
)
from lbds.schemas.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

FIELDS = (
    "frame_number",
    "timestamp_s",
    "stamp_camera_mid_exposure",
    "stamp_data_received",
    "stamp_transmit",
    "position",
    "orientation_xyzw",
    "markers",
)
MARKER_SIZE_M = 0.014
MEAN_ERROR_M = 0.0004
MARKER_RESIDUAL_M = 0.0002
MARKER_PARAMS = 0x02 | 0x08  # point-cloud solved, has a model: what Motive 2.1 sends (fixtures)


def _free_udp_port(address: str) -> int:
    """A UDP port nobody uses right now on ``address`` (for data_port=0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((address, 0))
        return int(probe.getsockname()[1])


class NatNetServer:
    """A Motive look-alike serving one rigid body of the virtual rig (start it once).

    Args:
        frames: all frames of a mocap stream (``simulate_mocap`` with ``loss=0``).
        model: the mocap model the frames came from (body id and name, clock, rate); default
            ``MocapModel()``.
        natnet_version: the NatNet version to speak (2.5 … 4.1).
        loss: fraction of frames to drop, in bursts of ``model.mean_loss_burst`` frames.
        seed: seeds the loss process.
        address: the interface to serve on.
        command_port: 1510 like Motive; 0 picks a free port.
        data_port: 1511 like Motive; 0 picks a free port (advertised in SERVERINFO from 3.0).
        multicast: a group to stream to (e.g. ``239.255.42.99``), or ``None`` for unicast.
        app_name, app_version: what SERVERINFO says the server is.
        stream_on_connect: start streaming at the first NAT_CONNECT (so a client sees the run
            from its first frame); ``False`` starts at :meth:`start`.

    Raises:
        ConfigError: the frames lack a field, or an option is out of range.
    """

    def __init__(
        self,
        frames: SensorSamples,
        *,
        model: MocapModel | None = None,
        natnet_version: nn.Version | Sequence[int] = (3, 0, 0, 0),
        loss: float = 0.0,
        seed: int = 0,
        address: str = "127.0.0.1",
        command_port: int = nn.COMMAND_PORT,
        data_port: int = nn.DATA_PORT,
        multicast: str | None = None,
        app_name: str = "Motive",
        app_version: nn.Version | Sequence[int] = (2, 1, 0, 0),
        stream_on_connect: bool = True,
    ) -> None:
        missing = [name for name in FIELDS if name not in frames.fields]
        if missing:
            raise ConfigError(f"NatNet server: the mocap frames lack {', '.join(missing)}")
        if not 0.0 <= loss < 1.0:
            raise ConfigError(f"NatNet server: loss {loss} must be in [0, 1)")
        for name, port in (("command_port", command_port), ("data_port", data_port)):
            if not 0 <= port <= 0xFFFF:
                raise ConfigError(f"NatNet server: {name} {port} is not a UDP port")
        try:
            if multicast is not None and not ipaddress.IPv4Address(multicast).is_multicast:
                raise ValueError(f"multicast {multicast} is not a multicast group address")
            ipaddress.IPv4Address(address)
            self.version = nn.Version.of(natnet_version)
            nn.layout(self.version)
            self.app_version = nn.Version.of(app_version)
        except ValueError as err:
            raise ConfigError(f"NatNet server: {err}") from err
        self.model = model = model or MocapModel()
        self.address = address
        self.multicast = multicast
        self.app_name = app_name
        self.stream_on_connect = stream_on_connect
        self._fields = frames.fields
        self._n = len(frames)
        self._lost = burst_losses(np.random.default_rng(seed), self._n, loss, model.mean_loss_burst)
        self._requested_ports = (command_port, data_port)
        self._command: socket.socket | None = None
        self._sender: socket.socket | None = None
        self._data_port = data_port
        self._clients: dict[tuple[str, int], float] = {}  # command address → last heard
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._streaming = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stream_start = 0.0
        self._latest: bytes | None = None
        self.done = threading.Event()
        self.sent = 0
        self.dropped = 0
        self.unheard = 0  # frames due while no client was connected (unicast)
        self.malformed = 0
        self.keepalives = 0
        self.restarts = 0
        self._down = threading.Event()  # quit for a restart: nothing is served
        self.sent_frame_numbers: list[int] = []
        self.dropped_frame_numbers: list[int] = []

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> Self:
        """Bind the ports and serve in background threads.

        Raises:
            DeviceError: a port cannot be bound.
        """
        try:
            self._bind(*self._requested_ports)
        except DeviceError:
            self.stop()
            raise
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._serve_commands, name="natnet-commands", daemon=True),
            threading.Thread(target=self._stream, name="natnet-stream", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        if not self.stream_on_connect:
            self._streaming.set()
        log.info(
            "NatNet server (NatNet %s) on %s: commands %d, data %d (%s), %d frames",
            self.version,
            self.address,
            self.command_port,
            self.data_port,
            f"multicast {self.multicast}" if self.multicast else "unicast",
            self._n,
        )
        return self

    def _bind(self, command_port: int, data_port: int) -> None:
        """Open the command socket on ``command_port`` and the sender (0: free ports)."""
        try:
            command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._command = command
            command.bind((self.address, command_port))
            sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sender = sender
            if self.multicast:
                sender.setsockopt(
                    socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.address)
                )
                sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sender.bind((self.address, 0))
            self._data_port = data_port or _free_udp_port(self.address)
        except OSError as err:
            raise DeviceError(
                f"NatNet server: cannot serve on {self.address}:{command_port} "
                f"({err.strerror or err}); is Motive or another emulator running?"
            ) from err

    def restart(self, *, down_s: float) -> None:
        """Quit, stay away ``down_s``, and serve again on the same ports, streaming on.

        Like Motive restarted while its cameras run on: the clients are forgotten (each must
        connect again) and the frames due while it was away are ``unheard``; frame numbers go on.

        Raises:
            DeviceError: the ports cannot be bound again.
        """
        ports = (self.command_port, self.data_port)
        self._down.set()
        with self._lock:
            self._clients.clear()
            sockets, self._command, self._sender = (self._command, self._sender), None, None
        for sock in sockets:
            if sock is not None:
                sock.close()
        if self._stop.wait(down_s):
            return
        self._bind(*ports)
        self._down.clear()
        self.restarts += 1
        log.info("NatNet server restarted on %s:%d", self.address, ports[0])

    def stop(self) -> None:
        """Stop serving and release the ports; safe to call twice."""
        self._stop.set()
        self._streaming.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads = []
        for sock in (self._command, self._sender):
            if sock is not None:
                sock.close()
        self._command = self._sender = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def wait_done(self, timeout: float | None = None) -> bool:
        """Wait until every frame has been sent or dropped."""
        return self.done.wait(timeout)

    @property
    def command_port(self) -> int:
        return int(self._command.getsockname()[1]) if self._command else self._requested_ports[0]

    @property
    def data_port(self) -> int:
        return self._data_port

    @property
    def clients(self) -> list[tuple[str, int]]:
        """The command addresses of the connected clients."""
        with self._lock:
            return list(self._clients)

    # --- what the server says -------------------------------------------------------------------

    def server_info(self) -> nn.ServerInfo:
        return nn.ServerInfo(
            app_name=self.app_name,
            app_version=self.app_version,
            natnet_version=self.version,
            hires_clock_hz=self.model.hires_clock_hz,
            data_port=self.data_port,
            multicast=self.multicast is not None,
            multicast_group=self.multicast or nn.MULTICAST_GROUP,
            has_connection_info=self.version.major >= 3,
        )

    def model_definitions(self) -> nn.ModelDefinitions:
        """The rigid body with its marker layout (as simulate_mocap places them), as Motive 2.1."""
        name, n = self.model.body_name, int(self._fields["markers"].shape[1])
        layout = marker_layout(np.random.default_rng(7))[:n]
        body = nn.RigidBodyDescription(
            name=name,
            body_id=self.model.body_id,
            marker_positions=tuple((float(x), float(y), float(z)) for x, y, z in layout),
            marker_labels=(0,) * n,
            marker_names=tuple(f"Marker{i + 1}" for i in range(n)),
        )
        return nn.ModelDefinitions(
            (
                body,
                nn.MarkerSetDescription(name, body.marker_names),
                nn.MarkerSetDescription("all", tuple(f"{name}_{i + 1}" for i in range(n))),
            )
        )

    def frame(self, k: int) -> nn.Frame:
        """Frame k of the stream, as Motive would send it."""
        f = self._fields
        markers = tuple((float(x), float(y), float(z)) for x, y, z in f["markers"][k])
        body_id = self.model.body_id
        mid = int(f["stamp_camera_mid_exposure"][k])
        transmit = int(f["stamp_transmit"][k])
        x, y, z = (float(v) for v in f["position"][k])
        qx, qy, qz, qw = (float(v) for v in f["orientation_xyzw"][k])
        body = nn.RigidBody(
            body_id=body_id,
            position=(x, y, z),
            orientation_xyzw=(qx, qy, qz, qw),
            mean_error=MEAN_ERROR_M,
            params=0x01,
            markers=tuple(
                nn.RigidBodyMarker(p, i + 1, MARKER_SIZE_M) for i, p in enumerate(markers)
            ),
        )
        return nn.Frame(
            frame_number=int(f["frame_number"][k]),
            marker_sets=(nn.MarkerSet(self.model.body_name, markers), nn.MarkerSet("all", markers)),
            other_markers=markers,
            rigid_bodies=(body,),
            labeled_markers=tuple(
                nn.LabeledMarker.of(
                    body_id,
                    i + 1,
                    p,
                    size=MARKER_SIZE_M,
                    params=MARKER_PARAMS,
                    residual=MARKER_RESIDUAL_M,
                )
                for i, p in enumerate(markers)
            ),
            legacy_timestamp_s=float(f["timestamp_s"][k]),  # what Motive 2.x puts there
            timestamp_s=float(f["timestamp_s"][k]),
            stamp_camera_mid_exposure=mid,
            stamp_data_received=int(f["stamp_data_received"][k]),
            stamp_transmit=transmit,
        )

    def _clock_ticks(self) -> int:
        """The emulated hi-res clock now (it reads frame 0's mid-exposure at the stream start)."""
        mid0 = int(self._fields["stamp_camera_mid_exposure"][0]) if self._n else 0
        if not self._stream_start:
            return mid0
        return mid0 + round((time.monotonic() - self._stream_start) * self.model.hires_clock_hz)

    # --- threads --------------------------------------------------------------------------------

    def _serve_commands(self) -> None:
        while not self._stop.is_set():
            sock = self._command
            if sock is None or self._down.is_set():  # away for a restart
                self._stop.wait(0.01)
                continue
            try:
                ready, _, _ = select.select([sock], [], [], 0.05)
                if not ready:
                    continue
                datagram, source = sock.recvfrom(65535)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            try:
                self._answer(sock, datagram, source)
            except OSError as err:
                log.debug("NatNet server: cannot answer %s: %s", source, err)

    def _answer(self, sock: socket.socket, datagram: bytes, source: tuple[str, int]) -> None:
        try:
            message = nn.decode(datagram, self.version, strict=False)
        except nn.NatNetError as err:
            self.malformed += 1
            log.warning("NatNet server: malformed command from %s:%d: %s", *source, err)
            return
        reply: nn.Message | None = None
        if isinstance(message, nn.Discovery):
            reply = self.server_info()
        elif isinstance(message, nn.Connect):
            with self._lock:
                self._clients[source] = time.monotonic()
            reply = self.server_info()
            log.info("NatNet server: %s connected from %s:%d", message.client_name, *source)
            if not self._streaming.is_set():
                self._streaming.set()
        elif isinstance(message, nn.RequestModelDef):
            reply = self.model_definitions()
        elif isinstance(message, nn.RequestFrameOfData):
            if self._latest is not None:
                sock.sendto(self._latest, source)
        elif isinstance(message, nn.KeepAlive):
            self.keepalives += 1
            with self._lock:
                if source in self._clients:
                    self._clients[source] = time.monotonic()
        elif isinstance(message, nn.Disconnect):
            with self._lock:
                self._clients.pop(source, None)
        elif isinstance(message, nn.EchoRequest):
            reply = nn.EchoResponse(message.client_stamp, self._clock_ticks())
        elif isinstance(message, nn.Request) and message.command == "FrameRate":
            reply = nn.Response(np.float32(self.model.rate_hz).tobytes())
        elif isinstance(message, nn.Request) and message.command == "AnalogSamplesPerMocapFrame":
            reply = nn.Response((0).to_bytes(4, "little"))
        else:
            reply = nn.UnrecognizedRequest()
        if reply is not None:
            sock.sendto(nn.encode(reply, self.version), source)

    def _destinations(self) -> list[tuple[str, int]]:
        if self.multicast:
            return [(self.multicast, self.data_port)]
        with self._lock:
            hosts = sorted({host for host, _port in self._clients})
        return [(host, self.data_port) for host in hosts]

    def _stream(self) -> None:
        self._streaming.wait()
        if self._stop.is_set():
            self.done.set()
            return
        mid = self._fields["stamp_camera_mid_exposure"]
        hz = float(self.model.hires_clock_hz)
        self._stream_start = start = time.monotonic()
        for k in range(self._n):
            due = start + (int(mid[k]) - int(mid[0])) / hz
            if self._stop.wait(max(0.0, due - time.monotonic())):
                break
            number = int(self._fields["frame_number"][k])
            if self._lost[k]:
                self.dropped += 1
                self.dropped_frame_numbers.append(number)
                continue
            datagram = nn.encode(self.frame(k), self.version)
            self._latest = datagram
            destinations = self._destinations()
            sender = self._sender
            if not destinations or sender is None or self._down.is_set():
                self.unheard += 1
                continue
            for destination in destinations:
                try:
                    sender.sendto(datagram, destination)
                except OSError as err:
                    log.debug("NatNet server: cannot send to %s:%d: %s", *destination, err)
            self.sent += 1
            self.sent_frame_numbers.append(number)
        self.done.set()
