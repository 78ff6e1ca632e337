"""The lower-envelope clock fit on synthetic stamps with one-sided latency."""

import numpy as np
import pytest

from lbds.dataset.clock_fit import fit_clock, lower_hull

RATE = 1.0 + 30e-6
OFFSET_S = 12.3
TICK_S = 0.0065536


def _stamps(
    rng: np.random.Generator, *, n: int = 6000, period_s: float = 0.005
) -> tuple[np.ndarray, np.ndarray]:
    """Device times with a 2 s gap; host times 0.5 ms + exp(1 ms) later, 1 % with 20 ms spikes."""
    t_device = 400.0 + np.arange(n) * period_s
    gap = (t_device > 410.0) & (t_device < 412.0)
    t_device = t_device[~gap]
    latency = 0.0005 + rng.exponential(0.001, t_device.size)
    spikes = rng.random(t_device.size) < 0.01
    latency[spikes] += 0.020
    return t_device, RATE * t_device + OFFSET_S + latency


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_envelope_recovers_rate_and_offset_despite_spikes_and_gap(seed: int) -> None:
    t_device, t_host = _stamps(np.random.default_rng(seed))
    fit = fit_clock(t_device, t_host, min_latency_s=0.0005)
    assert abs(fit.rate - RATE) < 1e-6
    assert abs(fit.offset_s - OFFSET_S) < 1e-4
    assert fit.n_points == t_device.size
    assert 0.0005 < fit.latency_median_s < 0.0025
    assert fit.latency_p95_s > fit.latency_median_s


def test_least_squares_would_fail_where_the_envelope_does_not() -> None:
    t_device, t_host = _stamps(np.random.default_rng(5))
    slope, intercept = np.polyfit(t_device, t_host, 1)
    assert abs(intercept + slope * 0 - OFFSET_S) > 1e-4 or abs(slope - RATE) > 1e-6
    fit = fit_clock(t_device, t_host)
    assert abs(fit.host_time(405.0) - (RATE * 405.0 + OFFSET_S)) < 0.0006  # 0.5 ms floor kept


def test_every_point_lies_on_or_above_the_line() -> None:
    t_device, t_host = _stamps(np.random.default_rng(3))
    fit = fit_clock(t_device, t_host)
    assert np.min(t_host - fit.host_time(t_device)) > -1e-9


def test_quantised_stamps_fit_within_half_a_tick() -> None:
    rng = np.random.default_rng(4)
    t_true = 800.0 + np.arange(4000) * 0.003 + rng.uniform(0, 1e-4)  # 333 Hz replies
    t_host = RATE * t_true + OFFSET_S + 0.0002 + rng.exponential(0.0005, t_true.size)
    stamps = np.floor(t_true / TICK_S) * TICK_S
    fit = fit_clock(stamps, t_host, min_latency_s=0.0002)
    for t in (t_true[0], t_true[-1]):
        assert abs(fit.host_time(t) - (RATE * t + OFFSET_S)) < TICK_S / 2
    assert abs(fit.rate - RATE) < 20e-6


def test_stamps_far_below_the_line_are_rejected() -> None:
    t_device, t_host = _stamps(np.random.default_rng(6))
    t_host = t_host.copy()
    t_host[[100, 2000]] -= 0.5  # corrupted device stamps
    fit = fit_clock(t_device, t_host)
    assert fit.n_rejected == 2
    assert abs(fit.rate - RATE) < 1e-6


def test_unsorted_input_and_errors() -> None:
    t_device, t_host = _stamps(np.random.default_rng(7), n=500)
    perm = np.random.default_rng(0).permutation(t_device.size)
    a, b = fit_clock(t_device, t_host), fit_clock(t_device[perm], t_host[perm])
    assert a.rate == pytest.approx(b.rate, abs=1e-12)
    assert a.offset_s == pytest.approx(b.offset_s, abs=1e-9)
    with pytest.raises(ValueError):
        fit_clock([1.0], [2.0])
    with pytest.raises(ValueError):
        fit_clock([1.0, 1.0], [2.0, 3.0])


def test_lower_hull_of_a_square_with_a_dip() -> None:
    x = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([0.0, -1.0, 5.0, 0.0])
    assert lower_hull(x, y).tolist() == [0, 1, 3]
