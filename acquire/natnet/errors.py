"""The errors of the NatNet codec (both directions import them, so they live apart)."""


class NatNetError(ValueError):
    """A datagram that cannot be decoded (the message says why)."""


class MalformedPacketError(NatNetError):
    """Truncated, oversized, undersized or inconsistent datagram."""


class UnknownVersionError(NatNetError):
    """A NatNet version whose layout this codec does not know."""
