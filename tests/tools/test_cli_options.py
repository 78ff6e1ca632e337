"""The CLI names its options in the library's errors (:func:`lbds.tools.cli.options.options_named`).

The library says what is wrong in its own words and marks the argument at fault (``parameter``)
or the one that would remedy it (``remedy``); the command line words them as its options.
"""

import pickle

import pytest

from lbds.schemas.errors import CalibrationMissing, ConfigError, InputError, LbdsError, OutputError
from lbds.tools.cli.options import in_option_words, options_named

OPTIONS = {"out": "--out", "duration_s": "--duration", "gyro_log": "--gyro"}
REMEDIES = {"calibration": " with --calibration FILE", "overwrite": " (--overwrite)"}


@pytest.mark.parametrize(
    ("error", "line"),
    [
        (OutputError("run.mcap: is a folder", parameter="out"), "--out run.mcap: is a folder"),
        (
            ConfigError("duration_s=0.5: give 1 to 600 seconds", parameter="duration_s"),
            "--duration 0.5: give 1 to 600 seconds",
        ),
        (
            ConfigError("duration_s applies to sensorhex scenarios", parameter="duration_s"),
            "--duration applies to sensorhex scenarios",
        ),
        (
            CalibrationMissing("run.mcap: the calibration has no R_camera_fog; give a calibration"),
            "run.mcap: the calibration has no R_camera_fog; give a calibration with "
            "--calibration FILE",
        ),
        (
            OutputError(
                "run.mcap: exists; give a new name, or overwrite it",
                parameter="out",
                remedy="overwrite",
            ),
            "--out run.mcap: exists; give a new name, or overwrite it (--overwrite)",
        ),
        (InputError("x.gcsv: no such file", parameter="gyro_log"), "--gyro x.gcsv: no such file"),
        (ConfigError("a: b", parameter="lens", remedy="target"), "a: b"),  # not this command's
    ],
)
def test_the_library_words_become_the_commands(error: LbdsError, line: str) -> None:
    assert in_option_words(error, OPTIONS, REMEDIES) == line


def test_options_named_rewords_and_keeps_the_error() -> None:
    @options_named(OPTIONS, REMEDIES)
    def command() -> None:
        raise InputError("x.gcsv: no such file", parameter="gyro_log")

    with pytest.raises(InputError, match=r"^--gyro x\.gcsv: no such file$") as caught:
        command()
    assert caught.value.parameter is None  # worded: an outer command does not word it again
    with options_named(OPTIONS), pytest.raises(ValueError, match=r"^--gyro x\.gcsv"):
        command()


def test_the_attributes_survive_pickling() -> None:
    """Errors cross process boundaries (export workers, device processes) with their marks."""
    again = pickle.loads(pickle.dumps(CalibrationMissing("run.mcap: no R_camera_imu")))
    assert (type(again), str(again), again.remedy) == (
        CalibrationMissing,
        "run.mcap: no R_camera_imu",
        "calibration",
    )
