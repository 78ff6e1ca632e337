"""A minimal pcapng reader for the tests: enhanced packet blocks → UDP datagrams.

Reads what Wireshark's dumpcap writes (pcapng, either byte order, any number of interfaces and
sections): section header, interface description (link type, ``if_tsresol``, ``if_tsoffset``) and
enhanced packet blocks; every other block is skipped. Packets are unpacked from Ethernet II (with
802.1Q tags), BSD loopback or raw IP to IPv4 and UDP; anything else (IPv6, TCP, fragments) is
skipped. No dependency beyond the standard library.
"""

import ipaddress
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

SECTION_HEADER = 0x0A0D0D0A
INTERFACE_DESCRIPTION = 0x00000001
ENHANCED_PACKET = 0x00000006
BYTE_ORDER_MAGIC = 0x1A2B3C4D

LINKTYPE_NULL = 0
LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = 101
LINKTYPE_IPV4 = 228

OPT_END = 0
IF_TSRESOL = 9
IF_TSOFFSET = 14


class PcapngError(ValueError):
    """The file is not pcapng or a block is cut short."""


@dataclass(frozen=True)
class UdpDatagram:
    """One captured UDP datagram.

    Attributes:
        timestamp_ns: capture time, ns since the Unix epoch.
        src, dst: IPv4 addresses as text.
        sport, dport: UDP ports.
        payload: the UDP payload.
    """

    timestamp_ns: int
    src: str
    sport: int
    dst: str
    dport: int
    payload: bytes


@dataclass
class _Interface:
    link_type: int
    ticks_per_s: int = 1_000_000  # default resolution: microseconds
    offset_s: int = 0


def _resolution(code: int) -> int:
    """Ticks per second of an ``if_tsresol`` value (bit 7: power of 2, else power of 10)."""
    return 2 ** (code & 0x7F) if code & 0x80 else 10 ** (code & 0x7F)


def _options(body: bytes, endian: str) -> Iterator[tuple[int, bytes]]:
    pos = 0
    while pos + 4 <= len(body):
        code, length = struct.unpack_from(endian + "HH", body, pos)
        if code == OPT_END:
            return
        yield code, body[pos + 4 : pos + 4 + length]
        pos += 4 + (length + 3) // 4 * 4


def blocks(data: bytes) -> Iterator[tuple[int, bytes, str]]:
    """(block type, block body, byte order) of every block."""
    pos, endian = 0, "<"
    while pos < len(data):
        if len(data) - pos < 12:
            raise PcapngError(f"block at byte {pos} is cut short")
        (raw_type,) = struct.unpack_from("<I", data, pos)
        if raw_type == SECTION_HEADER:
            (magic,) = struct.unpack_from("<I", data, pos + 8)
            endian = "<" if magic == BYTE_ORDER_MAGIC else ">"
            if struct.unpack_from(endian + "I", data, pos + 8)[0] != BYTE_ORDER_MAGIC:
                raise PcapngError(f"section at byte {pos} has no byte-order magic")
        block_type, length = struct.unpack_from(endian + "II", data, pos)
        if length < 12 or length % 4 or pos + length > len(data):
            raise PcapngError(f"block at byte {pos} has a bad length {length}")
        yield block_type, data[pos + 8 : pos + length - 4], endian
        pos += length


def _ipv4_udp(packet: bytes) -> tuple[str, int, str, int, bytes] | None:
    if len(packet) < 20 or packet[0] >> 4 != 4:
        return None
    header = (packet[0] & 0x0F) * 4
    _total, flags_fragment, protocol = struct.unpack_from(">H2xHxB", packet, 2)
    if protocol != 17 or flags_fragment & 0x3FFF:  # not UDP, or a fragment
        return None
    src = str(ipaddress.IPv4Address(packet[12:16]))
    dst = str(ipaddress.IPv4Address(packet[16:20]))
    if len(packet) < header + 8:
        return None
    sport, dport, udp_length = struct.unpack_from(">HHH", packet, header)
    payload = packet[header + 8 : header + udp_length]
    return src, sport, dst, dport, payload


def _network_layer(link_type: int, frame: bytes) -> bytes | None:
    if link_type == LINKTYPE_ETHERNET:
        pos, ethertype = 12, struct.unpack_from(">H", frame, 12)[0] if len(frame) >= 14 else 0
        while ethertype in (0x8100, 0x88A8) and len(frame) >= pos + 6:  # VLAN tags
            pos += 4
            ethertype = struct.unpack_from(">H", frame, pos)[0]
        return frame[pos + 2 :] if ethertype == 0x0800 else None
    if link_type == LINKTYPE_NULL:
        return frame[4:]
    if link_type in (LINKTYPE_RAW, LINKTYPE_IPV4):
        return frame
    return None


def udp_datagrams(path: Path | str) -> Iterator[UdpDatagram]:
    """Every IPv4 UDP datagram of a pcapng file, in file order."""
    data = Path(path).read_bytes()
    interfaces: list[_Interface] = []
    for block_type, body, endian in blocks(data):
        if block_type == SECTION_HEADER:
            interfaces = []
        elif block_type == INTERFACE_DESCRIPTION:
            (link_type,) = struct.unpack_from(endian + "H", body)
            interface = _Interface(link_type)
            for code, value in _options(body[8:], endian):
                if code == IF_TSRESOL and value:
                    interface.ticks_per_s = _resolution(value[0])
                elif code == IF_TSOFFSET and len(value) >= 8:
                    interface.offset_s = struct.unpack_from(endian + "q", value)[0]
            interfaces.append(interface)
        elif block_type == ENHANCED_PACKET:
            index, high, low, captured, _original = struct.unpack_from(endian + "5I", body)
            if index >= len(interfaces):
                raise PcapngError(f"packet on undeclared interface {index}")
            interface = interfaces[index]
            ip = _network_layer(interface.link_type, body[20 : 20 + captured])
            udp = _ipv4_udp(ip) if ip is not None else None
            if udp is None:
                continue
            ticks = high << 32 | low
            whole, part = divmod(ticks, interface.ticks_per_s)
            ns = (whole + interface.offset_s) * 1_000_000_000
            ns += part * 1_000_000_000 // interface.ticks_per_s
            yield UdpDatagram(ns, udp[0], udp[1], udp[2], udp[3], udp[4])
