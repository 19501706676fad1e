"""The turn at which the filter takes the yaw-rate scale's Jacobian.

The prediction's ∂yaw/∂k is the turn k scales (the odometry's yaw rate less the wheel
asymmetry's share) times dt. Taken at each
noisy sample, the wheels' noise is in the regressor and biases k towards 0 (errors in
variables, ``tools/derive_ekf.py``: transition_jacobians): on a simulated straight
with a course believed to 1.6° and the antenna 0.3 m ahead, k fell 1.0 → 0.77 in 40 s
(``tests/test_fusion_rtk.py``). This gives the core an estimate of the noise-free turn
instead: the samples' exponential average less the asymmetry's share, shrunk towards 0
by how much of the wheels' turn is noise, (ω̄ − a·v/L2)·ω̄²/(ω̄² + σ²), σ² the
average's variance by the filter's own wheel noise model. The average comes from the
odometry alone and is kept with the step; the asymmetry is the state's when the step
is applied, so a step re-applied after a late fix comes out as it would have with the
fix in time. A straight (ω̄ within its noise) then adds nothing to the heading's
correlation with k, whatever the asymmetry's estimate; a turn keeps nearly all of it.
"""

from __future__ import annotations

# The average's time constant: a 5 Hz receiver's period, short against a turn's onset
# (as the lever arm's averaged ω in the course, fusion.aiding).
_TAU_S = 0.2


class ScaleRegressor:
    """Causal estimate of the odometry's noise-free turn, one sample at a time."""

    __slots__ = ("_mean",)

    def __init__(self) -> None:
        self._mean = 0.0

    def clear(self) -> None:
        """Forget the average (a gap in the odometry)."""
        self._mean = 0.0

    def on_sample(self, w: float, dt: float, var_w: float) -> tuple[float, float]:
        """(the average, its noise variance) after the sample ``w`` (rad/s) over ``dt`` s
        whose variance by the noise model is ``var_w`` (rad²/s²); :func:`regressor_turn`
        of them is the turn for this step."""
        a = dt / (_TAU_S + dt)
        m = self._mean + a * (w - self._mean)
        self._mean = m
        # The average's variance for white samples: a·var_w/(2 − a) in steady state.
        return m, a * var_w / (2.0 - a)


def regressor_turn(w_avg: float, w_var: float, asym: float, v: float, l2: float) -> float:
    """The turn the core takes k's Jacobian at: the average ``w_avg`` less the wheel
    asymmetry's share ``asym``·``v``/``l2``, shrunk by how far the wheels' own turn
    ``w_avg`` stands out of its noise ``w_var``: ``w_avg``²/(``w_avg``² + ``w_var``), 1 in
    a turn, 0 on a straight. One spelling for the step as it is made and as a rewind
    re-applies it.

    The factor is the wheels' turn's, not the turn's less the asymmetry: on a straight
    the wheels read no turn, and an asymmetry not yet learnt (1.8 % ± 0.6 % after the
    first course, seed 7004 of the rtk preset) made ``w_avg − asym·v/l2`` a turn
    standing out of the noise; the courses that then taught the asymmetry moved k with
    it, 1.0 → 1.33 on 30 s of straight, and the first arc paid for it with 2° of
    heading."""
    turn = w_avg - asym * v / l2
    oo = w_avg * w_avg
    d = oo + w_var
    # In the C core's order (_ekf7.c: predict_averaged), so both cores give the same doubles.
    return turn * oo / d if d > 0.0 else 0.0


# Above this a sharpened variance is as good as infinite (the turn is no regressor).
_HUGE = 1e300


def sharpened(w_avg: float, w_var: float) -> float:
    """The noise variance at which :func:`regressor_turn`'s shrink ω̄²/(ω̄² + ·) is
    ω̄⁴/(ω̄⁴ + ``w_var``²): a turn within its noise kept far less of it, one beyond
    kept more; used on the RTK noise set.

    There the heading's process noise is near the wheels' own, and the little of a
    straight's wheel noise the plain shrink leaves in k's Jacobian (its ω̄ is ~0.2 of
    the after set's σ, so ~4 % of it) is what the heading's corrections then read as a
    k: 40 s of straight with an exact course moved k 1.0 → 0.96 on average, 0.93 at
    worst (``tests/test_fusion_rtk.py``); sharpened, 0.996. On the consumer sets the
    heading noise is far above the wheels' and the plain shrink stays (sharpened on
    every set, the slip preset lost 9 % of its position on seeds 7000–7005)."""
    oo = w_avg * w_avg
    if oo <= 0.0:
        return _HUGE if w_var > 0.0 else 0.0
    return min(w_var * w_var / oo, _HUGE)
