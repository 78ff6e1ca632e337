"""The exceptions of lbds: one base class, a few specific kinds.

Every message is one line, ``<thing>: <problem and what to do>``, in the library's own words: it
names the thing at fault (a file, a field, a device, an argument's value) and the problem, never a
command-line option. A front end that took the value under its own name adds that name:
:attr:`LbdsError.parameter` says which argument's value is at fault (the message then begins with
that value), :attr:`LbdsError.remedy` which argument, given or changed, would remedy it (the one
that supplies what is missing, say; the message then ends with that remedy in the library's
words). The command line (``lbds.tools.cli``) puts its option's name before the value and after
the remedy (:func:`lbds.tools.cli.options.in_option_words`), and turns any :class:`LbdsError`
into one line on stderr and exit status 1.

A file that is not there ("no such file") is an error of what the file should have been: a
recording's is a :class:`RecordingError`, a split's a :class:`SplitError`, and that of every other
input a caller names (a calibration file, a gyro log, a rig file, a source to import, a detections
CSV) an :class:`InputError`: an argument outside its domain, a path to nothing. A
:class:`ConfigError` is a choice that is wrong or does not fit (a scenario name, a setting, a rig
file's contents), never a missing file.
"""


class LbdsError(Exception):
    """Base of every error lbds raises on purpose.

    Args:
        message: ``<thing>: <problem and what to do>``.
        parameter: the library's name of the argument whose value is at fault (``"out"``,
            ``"duration_s"``); the message then begins with that value, with
            ``<parameter>=<value>`` where the value alone would not name the thing, or with the
            parameter's name where the value is not the problem (``"duration_s applies to …"``).
        remedy: the library's name of the argument that, given or changed, would remedy the
            error (``"calibration"``, ``"gyro"``, ``"exposure_s"``, ``"overwrite"``); the message
            then ends with that remedy in words (``…; give a calibration file``), after which a
            front end can name its own option for the argument.
    """

    def __init__(
        self, message: str, *, parameter: str | None = None, remedy: str | None = None
    ) -> None:
        super().__init__(message)
        self.parameter = parameter
        self.remedy = remedy


class RecordingError(LbdsError):
    """A recording (MCAP file) is missing, truncated, not MCAP, or lacks what a stage needs."""


class CalibrationMissing(RecordingError):  # noqa: N818 - named for what it says
    """The calibration (the recording's record and the files laid over it) lacks a field a stage
    needs (``R_camera_fog``, ``camera_matrix``); its :attr:`remedy` is ``"calibration"``: a
    calibration file that has the field."""

    def __init__(self, message: str, *, parameter: str | None = None) -> None:
        super().__init__(message, parameter=parameter, remedy="calibration")


class ConfigError(LbdsError):
    """A choice is wrong or does not fit: a scenario or split name, a setting, an argument that
    does not go with another, a rig file's contents."""


class DeviceError(LbdsError):
    """A device cannot be opened, answers wrongly, or vanished."""


class SplitError(LbdsError):
    """A benchmark split (HDF5 file) is missing, broken, or does not follow the layout."""


class InputError(LbdsError, ValueError):
    """An argument of a library function is outside its domain (shape, range, type, or a path to
    an input file that is not there).

    Also a :class:`ValueError`, so code written against numpy-style functions keeps working.
    """


class OutputError(LbdsError):
    """An output cannot be written: it is an input, its disk is full, or its folder is read-only."""


class SyncResultError(RecordingError):
    """A sync result (``RUN.sync.json``) cannot be read or is not one."""


class SyncMismatch(SyncResultError):  # noqa: N818 - named for what it says
    """A sync result was made of another recording, or with another calibration, than the one
    it is used with."""
