"""Device ticks → ns: exact for a spec's decimal rate and a camera's integer tick rate."""

from fractions import Fraction

from hypothesis import given
from hypothesis import strategies as st

from lbds.acquire.device import ticks_to_ns


@given(ticks=st.integers(0, 2**64), rate=st.sampled_from([600.0, 333.3, 1000.0, 197.455, 0.5]))
def test_ticks_at_a_decimal_rate_are_the_exact_fraction_rounded(ticks: int, rate: float) -> None:
    exact = Fraction(ticks * 1_000_000_000) / Fraction(str(rate))
    got = ticks_to_ns(ticks, rate)
    assert abs(got - exact) <= Fraction(1, 2)
    assert got == int(exact + Fraction(1, 2))  # a tie goes up


@given(ticks=st.integers(0, 2**64), tick_hz=st.sampled_from([10**9, 125_000_000, 10**6, 3]))
def test_a_camera_s_integer_tick_rate_rounds_half_up(ticks: int, tick_hz: int) -> None:
    assert ticks_to_ns(ticks, tick_hz) == (ticks * 10**9 + tick_hz // 2) // tick_hz
