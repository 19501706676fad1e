"""The reported height: smooth on flat ground, honest σ, robust to a multipath jump."""

import datetime as dt
import itertools
import math
import random

import pytest

from msd700d.fusion.height import HeightFilter
from msd700d.protocol.nmea_fused import fused_time


def _run(heights, sigma=3.0, rate_hz=10):
    f = HeightFilter()
    out = []
    for i, h in enumerate(heights):
        f.update(float(i), h, sigma)
        out.extend(f.at(i + k / rate_hz) for k in range(rate_hz))
    return f, out


def test_flat_ground_gives_a_smooth_height_and_a_small_climb():
    rng = random.Random(3)
    slow, heights = 0.0, []
    for _ in range(300):  # 3 m 1-sigma fixes, 70 % of the variance a slow wander
        slow = 0.97 * slow + rng.gauss(0.0, 2.5 * math.sqrt(1 - 0.97**2))
        heights.append(700.0 + slow + rng.gauss(0.0, 1.64))
    _, out = _run(heights)
    climbs = [(b[0] - a[0]) * 10 for a, b in itertools.pairwise(out)]
    assert max(abs(c) for c in climbs[600:]) < 0.15  # raw fixes: ~20 m/s (after a minute to settle)
    assert abs(out[-1][0] - 700.0) < 2 * out[-1][1]
    # The slow share of the fix error never averages out: σ stays above it.
    assert math.sqrt(0.7) * 3.0 <= out[-1][1] < 3.0


def test_a_multipath_jump_is_ignored_and_a_real_step_taken_after_five_fixes():
    f, out = _run([700.0] * 20 + [760.0] + [700.0] * 5)
    assert f.rejected == 1 and out[-1][0] == pytest.approx(700.0)
    f, out = _run([700.0] * 20 + [760.0] * 40)
    assert f.rejected == 5 and out[-1][0] == pytest.approx(760.0, abs=1.0)


def test_bad_heights_are_counted_not_used():
    f = HeightFilter()
    assert not f.update(0.0, math.nan, 1.0) and not f.update(0.0, 700.0, 0.0)
    assert f.rejected == 2 and not f.ready
    with pytest.raises(ValueError):
        f.at(0.0)


def test_fused_time_carries_the_date_over_midnight_and_guesses_it_when_missing():
    now = dt.datetime(2026, 12, 14, 0, 0, 5, tzinfo=dt.UTC)
    assert fused_time(86399.5, (2026, 12, 13), 1.0, now) == (pytest.approx(0.5), (2026, 12, 14))
    # No date from the receiver: the day that puts the fix nearest the system clock.
    assert fused_time(86399.0, None, 0.5, now) == (pytest.approx(86399.5), (2026, 12, 13))
    assert fused_time(3.0, None, 0.0, now)[1] == (2026, 12, 14)
