"""The one clock map of the time model."""

import numpy as np
import pytest

from lbds.schemas.clock import ClockMap


def test_host_and_device_time_invert_each_other_and_shift() -> None:
    clock = ClockMap(rate=1.00002, offset_s=-43.375)
    device = np.array([0.0, 10.0, 1234.5678])
    host = clock.host_time(device)
    np.testing.assert_allclose(host, 1.00002 * device - 43.375)
    np.testing.assert_allclose(clock.device_time(host), device, rtol=0, atol=1e-12)
    later = clock.shifted(2.5)  # device times counted 2.5 s later
    np.testing.assert_allclose(later.host_time(device - 2.5), host, atol=1e-12)


def test_json_round_trip_uses_the_sync_files_keys() -> None:
    clock = ClockMap(rate=0.99993, offset_s=-1374.734182)
    assert clock.to_json() == {"offset_s": -1374.734182, "rate": 0.99993}
    assert ClockMap.from_json(clock.to_json()) == clock
    with pytest.raises(KeyError):
        ClockMap.from_json({"offset_s": 1.0})
