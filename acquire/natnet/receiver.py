"""A receiver's decoder: :func:`.decode.decode` that counts and logs instead of raising."""

import logging
import time
from dataclasses import dataclass, field

from lbds.acquire.natnet.decoding import decode
from lbds.acquire.natnet.errors import NatNetError
from lbds.acquire.natnet.layouts import Version
from lbds.acquire.natnet.messages import Message

#: The package's logger: its lines name ``lbds.acquire.natnet``, as before the codec was split.
log = logging.getLogger(__name__.rpartition(".")[0])


@dataclass
class PacketDecoder:
    """Decodes one server's datagrams with its NatNet version; never raises.

    What it cannot decode it counts in ``malformed`` and logs in one line (at most one warning a
    second; the rest at debug level, with the number skipped in the next warning).

    Attributes:
        version: the server's NatNet version (``None`` until SERVERINFO has arrived).
        name: prefix of the log lines (the device name).
        malformed: how many datagrams could not be decoded.
        last_error: why the last of them could not.
    """

    version: Version | None = None
    name: str = "natnet"
    malformed: int = 0
    last_error: str = ""
    _last_warning: float = field(default=-1e9, repr=False)
    _quiet: int = field(default=0, repr=False)

    def decode(self, datagram: bytes, *, source: str = "", strict: bool = True) -> Message | None:
        """The message, or ``None`` (counted and logged) if the datagram cannot be decoded."""
        try:
            return decode(datagram, self.version, strict=strict)
        except NatNetError as err:
            self.reject(f"{err}", source=source)
            return None

    def reject(self, reason: str, *, source: str = "") -> None:
        """Count and log one datagram that cannot be used."""
        self.malformed += 1
        self.last_error = reason
        origin = f" from {source}" if source else ""
        now = time.monotonic()
        if now - self._last_warning >= 1.0:
            more = f" ({self._quiet} more since the last report)" if self._quiet else ""
            log.warning("%s: malformed NatNet datagram%s: %s%s", self.name, origin, reason, more)
            self._last_warning, self._quiet = now, 0
        else:
            self._quiet += 1
            log.debug("%s: malformed NatNet datagram%s: %s", self.name, origin, reason)
