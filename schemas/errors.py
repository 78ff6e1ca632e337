"""The exceptions of lbds: one base class, a few specific kinds.

The command line turns any :class:`LbdsError` into one line on stderr and exit status 1, so every
message names the thing at fault and says what to do about it.
"""


class LbdsError(Exception):
    """Base of every error lbds raises on purpose."""


class RecordingError(LbdsError):
    """A recording (MCAP file) is missing, truncated, not MCAP, or lacks what a stage needs."""


class ConfigError(LbdsError):
    """A command-line option, scenario name or rig file is wrong."""


class DeviceError(LbdsError):
    """A device cannot be opened, answers wrongly, or vanished."""


class SplitError(LbdsError):
    """A benchmark split (HDF5 file) is missing, broken, or does not follow the layout."""


class InputError(LbdsError, ValueError):
    """An argument of a library function is outside its domain (shape, range, type).

    Also a :class:`ValueError`, so code written against numpy-style functions keeps working.
    """


class OutputError(LbdsError):
    """An output cannot be written: it is an input, its disk is full, or its folder is read-only."""
