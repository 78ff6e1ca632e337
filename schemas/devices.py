"""Constants of the thesis rig's devices that more than one stage needs (one home each).

A rig file or a recording's ``lbds.rig`` record may state other values for its own devices
(``rate_hz``, ``timer_tick_s``, gain scales); these are the defaults and the fixed facts of the
protocols (docs/architecture.md, "Devices").
"""

#: Fizoptika VG941-3MD output rate (thesis §4.4): its sample counter / this = device seconds.
FOG_RATE_HZ = 600.0
#: MicroStrain 3DM-GX1 timer tick: 6.5536 ms (16-bit, wraps); ticks × this = device seconds.
GX1_TICK_NS = 6_553_600
GX1_TICK_S = GX1_TICK_NS / 1e9
#: Bytes of a 3DM-GX1 raw-sensor reply (command 0x01).
GX1_RAW_REPLY_BYTES = 23
#: 3DM-GX1 conversion: physical = counts ÷ (GX1_COUNTS_SCALE / gain scale) (rad/s, g, gauss).
GX1_COUNTS_SCALE = 32_768_000
#: Bits on the wire per byte of an 8N1 serial line.
SERIAL_BITS_PER_BYTE = 10


def gx1_counts_per_unit(gain_scale: float) -> float:
    """Counts per physical unit of a 3DM-GX1 vector whose EEPROM gain scale is ``gain_scale``."""
    return GX1_COUNTS_SCALE / float(gain_scale)
