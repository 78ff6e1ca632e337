"""The ``natnet`` backend: OptiTrack Motive's rigid bodies and markers over NatNet (UDP).

open() speaks to Motive's command port like OptiTrack's own client: NAT_CONNECT → SERVERINFO (the
server's application, its NatNet version, and from NatNet 3.0 the frequency of the clock that
stamps every frame), then REQUEST_MODELDEF → MODELDEF (the rigid bodies' names). Frames arrive on
the data port, multicast (joining the group) or unicast (kept alive with NAT_KEEPALIVE every
``keepalive_s``; after :data:`RECONNECT_S` without a frame, each keep-alive is a NAT_CONNECT
every :data:`RECONNECT_S`, so that a restarted Motive, which forgot its clients, streams to this
one again within that). Each datagram's host time is the kernel's receive stamp
(SO_TIMESTAMPNS, read with recvmsg), on the recorder's CLOCK_REALTIME; the receive buffer is made
large (8 MiB asked) so that a busy recorder loses nothing.

Datagrams that reached the host but found the socket's receive buffer full (the recorder did not
drain it in time) are dropped by the kernel, which counts them per socket; with SO_RXQ_OVFL the
count so far comes with every datagram received after them. They are the recorder's loss, not
the device's: ``counters.kernel_dropped`` counts them, and the frame-number gaps they leave are
not counted in ``counters.device_lost`` (which keeps what Motive or the network lost). Drops after
the last datagram received are seen by neither count.

Rig-file settings (all but ``server`` optional)::

    mocap:
      backend: natnet
      server: 192.168.0.106      # Motive's address
      local: 0.0.0.0             # the interface to listen on (and to join the group on)
      command_port: 1510
      data_port: 1511
      multicast: 239.255.42.99   # or null for unicast
      keepalive_s: 1.0
      body_names: {2: SensoRHex} # rename rigid bodies (ids → names) over MODELDEF's names
      silence_s: 2.0             # no frame for this long: the device vanished (DeviceError)
      reply_timeout_s: 1.0       # per try (3 tries) for SERVERINFO and MODELDEF
      receive_buffer_bytes: 8388608

Frames that arrive on the command socket (some NatNet servers send unicast data there, and
REQUEST_FRAMEOFDATA answers there) are used as well. When a frame shows a rigid body without a
name, or says the tracked models changed, the client asks for MODELDEF again (at most every 5 s).
"""

import contextlib
import dataclasses
import errno
import functools
import ipaddress
import logging
import re
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from lbds.acquire import natnet as nn
from lbds.acquire.device import Device, Sample, host_now_ns, register
from lbds.acquire.messages import natnet_frame, natnet_marker, natnet_rigid_body, pose_stamped
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux (asm-generic); SCM_ = SO_
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: the socket's drop count, as a u32
ANCILLARY_BYTES = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
RECEIVE_BUFFER_BYTES = 8 * 1024 * 1024
MAX_DATAGRAM = 65535 + 4
REQUEST_TRIES = 3
MODELDEF_RETRY_S = 5.0
MAX_DRAIN = 10_000  # datagrams taken from one socket per read, so a flood cannot stall read()
#: Unicast: no frame for this long, and the keep-alives become NAT_CONNECTs this often.
RECONNECT_S = 0.25


@dataclass(frozen=True)
class Settings:
    """The backend's rig-file settings, checked."""

    server: str
    local: str = "0.0.0.0"
    command_port: int = nn.COMMAND_PORT
    data_port: int = nn.DATA_PORT
    multicast: str | None = None
    keepalive_s: float = 1.0
    body_names: dict[int, str] = field(default_factory=dict)
    silence_s: float = 2.0
    reply_timeout_s: float = 1.0
    receive_buffer_bytes: int = RECEIVE_BUFFER_BYTES

    @classmethod
    def of(cls, device: str, config: dict[str, Any]) -> "Settings":
        """Settings from a device's rig-file entry.

        Raises:
            ConfigError: an unknown key, or a value of the wrong kind.
        """
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(config) - known)
        if unknown:
            raise ConfigError(
                f"device {device!r} (natnet): unknown setting(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        if "server" not in config:
            raise ConfigError(f"device {device!r} (natnet): needs 'server:', Motive's IP address")
        try:
            values = dict(config)
            server = _ipv4(values.pop("server"), "server")
            local = _ipv4(values.pop("local", "0.0.0.0"), "local")
            multicast = values.pop("multicast", None)
            if multicast is not None:
                multicast = _ipv4(multicast, "multicast")
                if not ipaddress.IPv4Address(multicast).is_multicast:
                    raise ValueError(f"multicast {multicast} is not a multicast group address")
            names = values.pop("body_names", None) or {}
            if not isinstance(names, dict):
                raise ValueError("body_names must map rigid body ids to names")
            body_names = {int(k): str(v) for k, v in names.items()}
            settings = cls(server, local, multicast=multicast, body_names=body_names)
            for key, value in values.items():
                kind = type(getattr(settings, key))
                settings = dataclasses.replace(settings, **{key: kind(value)})
        except (TypeError, ValueError) as err:
            raise ConfigError(f"device {device!r} (natnet): {err}") from err
        for key in ("command_port", "data_port"):
            if not 1 <= getattr(settings, key) <= 0xFFFF:
                raise ConfigError(f"device {device!r} (natnet): {key} must be a UDP port 1…65535")
        for key in ("keepalive_s", "silence_s", "reply_timeout_s"):
            if not getattr(settings, key) > 0:
                raise ConfigError(f"device {device!r} (natnet): {key} must be > 0")
        return settings


def _ipv4(value: Any, key: str) -> str:
    try:
        return str(ipaddress.IPv4Address(str(value)))
    except ValueError as err:
        raise ValueError(f"{key} {value!r} is not an IPv4 address") from err


@functools.cache
def _version_text(version: nn.Version) -> str:
    """``"3.0.0.0"``, made once per version rather than once per frame."""
    return str(version)


def topic_token(name: str, body_id: int) -> str:
    """A rigid body name as a ROS 2 topic token (letters, digits, _; not starting with a digit)."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", name).strip("_") or f"body_{body_id}"
    return f"body_{token}" if token[0].isdigit() else token


def _kernel_stamp(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    """The SO_TIMESTAMPNS receive time (ns, CLOCK_REALTIME) among recvmsg's ancillary data."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 8:
            seconds, nanoseconds = struct.unpack("@qq" if len(data) >= 16 else "@ii", data[:16])
            return int(seconds) * 1_000_000_000 + int(nanoseconds)
    return None


def _kernel_drops(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    """The socket's SO_RXQ_OVFL drop count (u32, since it opened) among the ancillary data.

    The kernel sends it only once it is non-zero, so None means none dropped (or not enabled).
    """
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= 4:
            return int(struct.unpack("@I", data[:4])[0])
    return None


class DropCount:
    """Turns the cumulative u32 drop counts of one socket into new drops."""

    def __init__(self) -> None:
        self.last = 0

    def update(self, count: int | None) -> int:
        """New drops since the previous count (the u32 wraps)."""
        if count is None:
            return 0
        new = (count - self.last) & 0xFFFFFFFF
        self.last = count
        return new


@register("natnet")
class NatNetClient(Device):
    """OptiTrack Motive over NatNet 2.5 … 4.1: frames and rigid-body poses with kernel stamps.

    Each frame becomes one ``/mocap/frame`` sample (``lbds_msgs/NatNetFrame``) and one
    ``/mocap/<body>/pose`` sample per rigid body, all with the frame's host receive time, its
    device time (camera mid-exposure ticks ÷ the clock frequency; Motive's timestamp for NatNet
    2.x; the host time for 2.5, which has neither) and the frame number as sequence.
    Frame-number gaps count as ``device_lost`` less the datagrams the kernel dropped from a full
    receive buffer (``kernel_dropped``, the recorder's loss); undecodable datagrams as
    ``malformed``.
    """

    own_process = True  # the recorder reads it in a process of its own

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        self.settings = Settings.of(name, config)
        self._data: socket.socket | None = None
        self._command: socket.socket | None = None
        self._decoder = nn.PacketDecoder(name=name)
        self.server_info: nn.ServerInfo | None = None
        self.model: nn.ModelDefinitions | None = None
        self._names: dict[int, str] = {}
        self._last_frame: int | None = None
        self._last_frame_at = 0.0
        self._next_keepalive = 0.0
        self._modeldef_requested_at = -1e9
        self.receive_buffer_bytes = 0
        self.kernel_timestamps = False
        self.drops_counted = False  # SO_RXQ_OVFL enabled on the data socket
        self._drops: dict[int, DropCount] = {}  # per open socket (fileno)
        self._sequence_gaps = 0
        self.counters.host_drops = "not exposed"

    # --- Device ---------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect to Motive, learn its versions, clock and rigid bodies, listen for frames.

        Raises:
            DeviceError: a port cannot be bound, the server does not answer, or it speaks a
                NatNet version lbds does not know.
        """
        self.close()
        self.server_info = self.model = self._decoder.version = None
        self._drops = {}
        try:
            self._data = self._open_data_socket()
            self._command = self._open_command_socket()
            self.server_info = self._connect()
            self._decoder.version = self.server_info.natnet_version
            self.model = self._request_model()
        except BaseException:
            self.close()
            raise
        self._names = {
            **(self.model.body_names() if self.model else {}),
            **self.settings.body_names,
        }
        self._last_frame = None
        now = time.monotonic()
        self._last_frame_at = now
        self._next_keepalive = now + self.settings.keepalive_s
        info = self.server_info
        log.info(
            "%s: %s %s at %s, NatNet %s, clock %d Hz, %s, rigid bodies %s",
            self.name,
            info.app_name,
            info.app_version,
            self.settings.server,
            info.natnet_version,
            info.hires_clock_hz,
            self._transport(),
            ", ".join(f"{i}={n}" for i, n in sorted(self._names.items())) or "none",
        )

    def read(self, timeout_s: float) -> list[Sample]:
        """Every frame that arrived within ``timeout_s`` (returns as soon as some did).

        Raises:
            DeviceError: not open, or no frame for ``silence_s`` (2 s).
        """
        if self._data is None or self._command is None:
            raise DeviceError(f"{self.name}: NatNet client is not open")
        deadline = time.monotonic() + max(0.0, timeout_s)
        samples: list[Sample] = []
        while True:
            now = time.monotonic()
            self._keep_alive(now)
            wait = max(0.0, min(deadline, self._next_keepalive) - now)
            try:
                ready, _, _ = select.select([self._data, self._command], [], [], wait)
            except (OSError, ValueError) as err:
                raise DeviceError(f"{self.name}: NatNet sockets failed ({err})") from err
            for sock in ready:
                samples.extend(self._drain(sock, is_data=sock is self._data))
            now = time.monotonic()
            if samples or now >= deadline:
                break
        if not samples and now - self._last_frame_at > self.settings.silence_s:
            raise DeviceError(
                f"{self.name}: no NatNet frames from {self.settings.server} for "
                f"{self.settings.silence_s:.1f} s"
            )
        return samples

    def close(self) -> None:
        """Say goodbye to a unicast server and release the sockets; safe to call twice."""
        if (
            self._command is not None
            and self.server_info is not None
            and not self.settings.multicast
        ):
            with contextlib.suppress(DeviceError):
                self._send(nn.Disconnect())
        for sock in (self._data, self._command):
            if sock is not None:
                sock.close()
        self._data = self._command = None

    def describe(self) -> dict[str, Any]:
        """Server, NatNet version, clock, rigid bodies and their markers, transport, buffer."""
        described: dict[str, Any] = {
            "backend": self.backend,
            "model": "OptiTrack Motive over NatNet",
            "server": self.settings.server,
            "local": self.settings.local,
            "command_port": self.settings.command_port,
            "data_port": self.settings.data_port,
            "transport": self._transport(),
            "keepalive_s": self.settings.keepalive_s if not self.settings.multicast else None,
        }
        info = self.server_info
        if info is None:
            return described
        bodies = []
        for body_id, name in sorted(self._names.items()):
            entry: dict[str, Any] = {"id": body_id, "name": name}
            for d in self.model.rigid_bodies if self.model else ():
                if d.body_id == body_id:
                    entry["parent_id"] = d.parent_id
                    entry["marker_offsets_m"] = [list(p) for p in d.marker_positions]
            bodies.append(entry)
        described.update(
            server_app=info.app_name,
            server_version=str(info.app_version),
            natnet_version=str(info.natnet_version),
            hires_clock_hz=info.hires_clock_hz,
            server_data_port=info.data_port if info.has_connection_info else None,
            server_multicast_group=info.multicast_group if info.multicast else None,
            rigid_bodies=bodies,
            receive_buffer_bytes=self.receive_buffer_bytes,
            receive_buffer_requested_bytes=self.settings.receive_buffer_bytes,
            kernel_timestamps=self.kernel_timestamps,
            kernel_drop_count=self.drops_counted,
        )
        return described

    # --- sockets --------------------------------------------------------------------------------

    def _transport(self) -> str:
        group = self.settings.multicast
        return f"multicast {group}" if group else "unicast"

    def _open_data_socket(self) -> socket.socket:
        s = self.settings
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, s.receive_buffer_bytes)
            # A multicast receiver binds the port on every address (Linux delivers by destination).
            sock.bind(("" if s.multicast else s.local, s.data_port))
            if s.multicast:
                membership = socket.inet_aton(s.multicast) + socket.inet_aton(s.local)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        except OSError as err:
            sock.close()
            where = f"{s.multicast or s.local}:{s.data_port}"
            hint = "is another NatNet client running?" if err.errno == errno.EADDRINUSE else ""
            raise DeviceError(
                f"{self.name}: cannot listen for NatNet data on {where} "
                f"({err.strerror or err}) {hint}".rstrip()
            ) from err
        granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        # Linux reports twice the size set (it adds room for its bookkeeping).
        self.receive_buffer_bytes = granted // 2 if sys.platform.startswith("linux") else granted
        if self.receive_buffer_bytes < s.receive_buffer_bytes:
            log.warning(
                "%s: the kernel granted a %.1f MiB receive buffer of the %.1f MiB asked "
                "(raise net.core.rmem_max)",
                self.name,
                self.receive_buffer_bytes / 2**20,
                s.receive_buffer_bytes / 2**20,
            )
        self.kernel_timestamps = self._enable_timestamps(sock)
        self.drops_counted = self._enable_drop_count(sock)
        self.counters.host_drops = "SO_RXQ_OVFL" if self.drops_counted else "not exposed"
        sock.setblocking(False)
        return sock

    def _open_command_socket(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024 * 1024)
            sock.bind((self.settings.local, 0))
        except OSError as err:
            sock.close()
            raise DeviceError(
                f"{self.name}: cannot open a NatNet command socket on {self.settings.local} "
                f"({err.strerror or err})"
            ) from err
        self._enable_timestamps(sock)
        self._enable_drop_count(sock)
        sock.setblocking(False)
        return sock

    def _enable_drop_count(self, sock: socket.socket) -> bool:
        """Ask the kernel for the socket's drop count with every datagram (SO_RXQ_OVFL)."""
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        except OSError as err:
            log.warning(
                "%s: the kernel does not report the datagrams it drops (%s); a full receive "
                "buffer then shows as frame-number gaps only",
                self.name,
                err.strerror,
            )
            return False
        self._drops[sock.fileno()] = DropCount()
        return True

    def _enable_timestamps(self, sock: socket.socket) -> bool:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            return True
        except OSError as err:
            log.warning(
                "%s: no kernel receive timestamps (%s); stamping datagrams when read",
                self.name,
                err.strerror,
            )
            return False

    def _send(self, message: nn.Message) -> None:
        assert self._command is not None
        target = (self.settings.server, self.settings.command_port)
        try:
            self._command.sendto(nn.encode(message), target)
        except OSError as err:
            raise DeviceError(
                f"{self.name}: cannot send to NatNet server {target[0]}:{target[1]} "
                f"({err.strerror or err})"
            ) from err

    def _receive(self, sock: socket.socket) -> tuple[bytes, int, str] | None:
        """One datagram with its kernel receive stamp, or ``None`` if none is waiting."""
        while True:
            try:
                data, ancillary, _flags, source = sock.recvmsg(MAX_DATAGRAM, ANCILLARY_BYTES)
                break
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:  # an ICMP "port unreachable" for an earlier send
                continue
            except OSError as err:
                raise DeviceError(
                    f"{self.name}: NatNet socket failed ({err.strerror or err})"
                ) from err
        stamp = _kernel_stamp(ancillary)
        if ancillary:
            drops = self._drops.get(sock.fileno())
            if drops is not None and (new := drops.update(_kernel_drops(ancillary))):
                self.counters.kernel_dropped += new
                self._book_gaps()
        return data, stamp if stamp is not None else host_now_ns(), f"{source[0]}:{source[1]}"

    def _await(self, kinds: tuple[type, ...], what: str) -> nn.Message | None:
        """The next command-port message of one of ``kinds`` within the reply timeout."""
        assert self._command is not None
        deadline = time.monotonic() + self.settings.reply_timeout_s
        while (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([self._command], [], [], left)
            if not ready:
                break
            while (received := self._receive(self._command)) is not None:
                data, _, source = received
                try:
                    message = nn.decode(data, self._decoder.version)
                except nn.NatNetError as err:
                    if isinstance(err, nn.UnknownVersionError):
                        raise DeviceError(f"{self.name}: {err}") from err
                    self._decoder.reject(f"{what}: {err}", source=source)
                    continue
                if isinstance(message, kinds):
                    return message
                log.debug(
                    "%s: ignoring %s while waiting for %s", self.name, type(message).__name__, what
                )
        return None

    # --- the handshake --------------------------------------------------------------------------

    def _connect(self) -> nn.ServerInfo:
        s = self.settings
        hello = nn.Connect()  # lbds 0.1, speaking NatNet up to 4.1
        info: nn.ServerInfo | None = None
        for _ in range(REQUEST_TRIES):
            self._send(hello)
            reply = self._await((nn.ServerInfo,), "server info")
            if isinstance(reply, nn.ServerInfo):
                info = reply
                break
        if info is None:
            raise DeviceError(
                f"{self.name}: no answer from NatNet server {s.server}:{s.command_port} within "
                f"{REQUEST_TRIES * s.reply_timeout_s:.1f} s; check that Motive streams "
                "(Data Streaming on), its address and the firewall"
            )
        try:
            nn.layout(info.natnet_version)
        except nn.UnknownVersionError as err:
            self._decoder.reject(str(err), source=f"{s.server}:{s.command_port}")
            self.counters.malformed = self._decoder.malformed
            raise DeviceError(f"{self.name}: {info.app_name} {info.app_version}: {err}") from err
        if info.has_connection_info:
            if info.multicast != bool(s.multicast) or (
                s.multicast and info.multicast_group != s.multicast
            ):
                log.warning(
                    "%s: the server streams %s but the rig file says %s",
                    self.name,
                    f"multicast to {info.multicast_group}" if info.multicast else "unicast",
                    self._transport(),
                )
            if info.data_port != s.data_port:
                log.warning(
                    "%s: the server streams to data port %d but the rig file says %d",
                    self.name,
                    info.data_port,
                    s.data_port,
                )
        return info

    def _request_model(self) -> nn.ModelDefinitions | None:
        for _ in range(REQUEST_TRIES):
            self._send(nn.RequestModelDef())
            self._modeldef_requested_at = time.monotonic()
            model = self._await((nn.ModelDefinitions,), "model definitions")
            if isinstance(model, nn.ModelDefinitions):
                return model
        log.warning(
            "%s: no model definitions from %s; rigid bodies are named by id until they come",
            self.name,
            self.settings.server,
        )
        return None

    def _keep_alive(self, now: float) -> None:
        silent = now - self._last_frame_at > RECONNECT_S
        if silent and not self.settings.multicast:  # a restarted server must hear from us again
            self._next_keepalive = min(self._next_keepalive, self._last_frame_at + RECONNECT_S)
        if now < self._next_keepalive:
            return
        if self.settings.multicast:
            self._next_keepalive = now + self.settings.keepalive_s
        elif silent:
            self._next_keepalive = now + RECONNECT_S
            self._send(nn.Connect())
        else:
            self._next_keepalive = now + self.settings.keepalive_s
            self._send(nn.KeepAlive())

    # --- frames ---------------------------------------------------------------------------------

    def _drain(self, sock: socket.socket, *, is_data: bool) -> list[Sample]:
        samples: list[Sample] = []
        for _ in range(MAX_DRAIN):
            received = self._receive(sock)
            if received is None:
                break
            data, host_ns, source = received
            message = self._decoder.decode(data, source=source)
            if isinstance(message, nn.Frame):
                samples.extend(self._frame_samples(message, host_ns))
            elif isinstance(message, nn.ModelDefinitions):
                self.model = message
                self._names = {**message.body_names(), **self.settings.body_names}
                log.info("%s: model definitions updated: %s", self.name, self._names)
            elif message is not None and is_data:
                self._decoder.reject(
                    f"unexpected {type(message).__name__} on the data port", source=source
                )
            elif message is not None:
                log.debug("%s: %s from %s", self.name, type(message).__name__, source)
        self.counters.malformed = self._decoder.malformed
        return samples

    def _device_ns(self, frame: nn.Frame, host_ns: int) -> int:
        assert self.server_info is not None
        hz = self.server_info.hires_clock_hz
        if hz > 0 and frame.stamp_camera_mid_exposure:
            return (frame.stamp_camera_mid_exposure * 1_000_000_000 * 2 + hz) // (2 * hz)
        if nn.layout(self.server_info.natnet_version).timestamp != "none":
            return round(frame.timestamp_s * 1e9)
        return host_ns

    def _count_sequence(self, number: int) -> bool:
        """Update the loss count from the frame number; ``False`` for a duplicate frame."""
        last = self._last_frame
        if last is not None:
            if number == last:
                log.debug("%s: duplicate frame %d dropped", self.name, number)
                return False
            if number < last:
                log.info("%s: frame numbers restarted at %d (after %d)", self.name, number, last)
            elif number > last + 1:
                self._sequence_gaps += number - last - 1
                self._book_gaps()
        self._last_frame = number
        return True

    def _book_gaps(self) -> None:
        """Frame-number gaps the kernel's drops do not explain are the device's (or network's)."""
        self.counters.device_lost = max(0, self._sequence_gaps - self.counters.kernel_dropped)

    def _frame_samples(self, frame: nn.Frame, host_ns: int) -> list[Sample]:
        assert self.server_info is not None
        if not self._count_sequence(frame.frame_number):
            return []
        self._last_frame_at = time.monotonic()
        self.counters.samples += 1
        if frame.tracked_models_changed or any(
            b.body_id not in self._names for b in frame.rigid_bodies
        ):
            self._refresh_model()
        device_ns = self._device_ns(frame, host_ns)
        sequence = frame.frame_number
        bodies = [
            natnet_rigid_body(
                body_id=b.body_id,
                name=self._names.get(b.body_id, f"body_{b.body_id}"),
                position=b.position,
                orientation_xyzw=b.orientation_xyzw,
                mean_error=b.mean_error,
                tracking_valid=b.tracking_valid,
            )
            for b in frame.rigid_bodies
        ]
        message = natnet_frame(
            host_ns=host_ns,
            natnet_version=_version_text(self.server_info.natnet_version),
            frame_number=frame.frame_number,
            timestamp_s=frame.timestamp_s,
            stamp_camera_mid_exposure=frame.stamp_camera_mid_exposure,
            stamp_data_received=frame.stamp_data_received,
            stamp_transmit=frame.stamp_transmit,
            hires_clock_hz=self.server_info.hires_clock_hz,
            rigid_bodies=bodies,
            labeled_markers=[
                natnet_marker(
                    model_id=m.model_id,
                    marker_id=m.marker_id,
                    position=m.position,
                    size=m.size,
                    params=m.params,
                    residual=m.residual,
                )
                for m in frame.labeled_markers
            ],
            timecode=frame.timecode,
            timecode_subframe=frame.timecode_subframe,
            params=frame.params,
        )
        samples = [Sample(topics.MOCAP_FRAME, message, host_ns, device_ns, sequence)]
        for b, body in zip(frame.rigid_bodies, bodies, strict=True):
            pose = pose_stamped(
                host_ns=host_ns, position=b.position, orientation_xyzw=b.orientation_xyzw
            )
            topic = topics.mocap_pose(topic_token(body["name"], b.body_id))
            samples.append(Sample(topic, pose, host_ns, device_ns, sequence))
        return samples

    def _refresh_model(self) -> None:
        """Ask for the model definitions again (bodies changed); at most every 5 s."""
        now = time.monotonic()
        if now - self._modeldef_requested_at >= MODELDEF_RETRY_S:
            self._modeldef_requested_at = now
            self._send(nn.RequestModelDef())
