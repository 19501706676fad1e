"""How well a config explains a recorded log, without ground truth.

A log is decoded once (:func:`decode_frames`: the daemon's decoders, whose output does
not depend on the noise keys) and then run through a fresh :class:`Estimator` per trial
config. Two scores come out of one run:

- **held-out fixes** (the default objective): after the heading is calibrated, every
  ``every_s`` seconds the GPS is withheld for ``horizon_s`` seconds (fixes and epochs:
  no course or speed either). At each withheld fix the filter's prediction of that fix —
  the antenna position plus the estimated wander, at the fix's epoch, with its
  covariance H P Hᵀ + R — is scored by the Gaussian negative log-likelihood of what the
  receiver reported. That asks the question a tuning must answer: where will the next
  fix be after a few seconds on the wheels alone, and how sure is the filter of it.
- **innovations**: the same likelihood for every fix the filter fuses, one step ahead
  (the prediction-error decomposition of the likelihood). Cheaper, but with the wander
  states it rewards configs that explain each fix by moving the wander: a one-second
  prediction cannot tell a slow wander from a filter that follows GPS.

docs/tuning.md has the measurement that chose between them. Both are means per scored
fix, so logs of different lengths weigh by their fixes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from ..config import Config
from ..fusion.augmented import IBX, IBY, IX, IY, IYAW, N
from ..fusion.estimator import Estimator
from ..messages import Frame, GpsEpoch, GpsFix, Message, WheelSpeeds
from ..pipeline import Decoders

_LOG_2PI = math.log(2.0 * math.pi)
# A fix's NIS counts at most this much in the innovation likelihood: a multipath jump the
# gate refuses must not decide the tune, yet refusing fixes must not be free either.
NIS_CAP = 30.0

OBJECTIVES = ("holdout", "innovations")


@dataclass(frozen=True)
class Holdout:
    """Withhold the GPS for ``horizon_s`` every ``every_s`` once calibrated (after
    ``settle_s``)."""

    horizon_s: float = 5.0
    every_s: float = 20.0
    settle_s: float = 10.0
    folds: int = 1  # runs with the gaps shifted by every_s / folds, scored together


@dataclass
class Decoded:
    """A log's messages, and what a tune needs to know about them up front."""

    messages: list[Message]
    fixes: int = 0  # GPS fixes with a position
    odometry: int = 0  # odometry samples with speeds
    span_s: float = 0.0  # first to last message


@dataclass
class Score:
    objective: str
    value: float  # the objective: mean NLL per scored fix (nats)
    scored: int  # fixes the objective was computed on
    holdout_nll: float = math.nan
    holdout_rms_m: float = math.nan  # RMS distance of the withheld fixes from their prediction
    innovation_nll: float = math.nan
    mean_nis: float = math.nan  # fused fixes' NIS (2 for a consistent 2-D filter)
    sigma_pos_m: float = math.nan  # mean per-axis position sigma of the calibrated poses
    sigma_heading_deg: float = math.nan
    fixes_used: int = 0
    fixes_rejected: int = 0
    calibrated: bool = False
    sigma_sources: dict[str, int] = field(default_factory=dict)


def decode_frames(frames: Iterable[Frame], cfg: Config) -> Decoded:
    """The messages the daemon's decoders make of ``frames`` (decoded once per tune: the
    tuned keys do not reach the decoders)."""
    dec = Decoders(cfg)
    out: list[Message] = []
    last_t = 0.0
    for frame in frames:
        out.extend(dec.decode(frame))
        last_t = frame.t
    out.extend(dec.flush(last_t))
    d = Decoded(out)
    for m in out:
        if type(m) is GpsFix and math.isfinite(m.lat) and math.isfinite(m.lon):
            d.fixes += 1
        elif type(m) is WheelSpeeds:
            d.odometry += 1
    if out:
        d.span_s = out[-1].t - out[0].t
    return d


class _Probe(Estimator):
    """The daemon's estimator with a tap on each fused fix's innovation likelihood."""

    def __init__(self, cfg: Config) -> None:
        super().__init__(cfg)
        self.innovation_terms: list[tuple[float, float]] = []  # (NIS, log det S)

    def _apply_event(self, e, first):  # type: ignore[no-untyped-def]
        if first and e.kind == "pos" and self.calibrated:
            d = e.data
            self.innovation_terms.append(fix_likelihood(self, d[0], d[1], d[2]))
        return super()._apply_event(e, first)


def fix_likelihood(est: Estimator, zx: float, zy: float, r_var: float) -> tuple[float, float]:
    """(NIS, log det S) of a fix at (zx, zy) with white variance ``r_var`` against the
    filter's current state: the measurement model of ``update_position``."""
    ekf = est.ekf
    s = ekf.s
    l1 = ekf.l1
    cy, sy = math.cos(s[IYAW]), math.sin(s[IYAW])
    y = np.array([zx - (s[IX] + l1 * cy + s[IBX]), zy - (s[IY] + l1 * sy + s[IBY])])
    H = np.zeros((2, N))
    H[0, IX] = H[1, IY] = H[0, IBX] = H[1, IBY] = 1.0
    H[0, IYAW], H[1, IYAW] = -l1 * sy, l1 * cy
    S = H @ ekf.P @ H.T + r_var * np.eye(2)
    det = float(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
    if not det > 0.0:
        return math.inf, 0.0
    nis = float(y @ np.linalg.solve(S, y))
    return nis, math.log(det)


def _nll(nis: float, logdet: float) -> float:
    """Negative log-likelihood of a 2-D Gaussian innovation."""
    return 0.5 * (nis + logdet) + _LOG_2PI


def score(
    decoded: Decoded, cfg: Config, objective: str = "holdout", holdout: Holdout | None = None
) -> Score:
    """Run ``cfg`` over the decoded log and score it (see the module's docstring).

    With ``objective="innovations"`` no fix is withheld: the run is the daemon's own, and
    its NIS and sigmas are the ones the before/after table shows."""
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; known: {', '.join(OBJECTIVES)}")
    if objective == "innovations":
        est, held, sig_pos, sig_yaw, n_pose = _run(decoded, cfg, None)
        return _result(objective, est, held, sig_pos, sig_yaw, n_pose)
    ho = holdout or Holdout()
    # Each fold shifts the gaps, so every stretch of the log is predicted once.
    est, held, sig_pos, sig_yaw, n_pose = _run(decoded, cfg, ho)
    for k in range(1, ho.folds):
        shifted = replace(ho, settle_s=ho.settle_s + k * ho.every_s / ho.folds)
        held += _run(decoded, cfg, shifted)[1]
    return _result(objective, est, held, sig_pos, sig_yaw, n_pose)


def _run(
    decoded: Decoded, cfg: Config, ho: Holdout | None
) -> tuple[_Probe, list[tuple[float, float]], float, float, int]:
    """One run; with ``ho`` the GPS is withheld in its gaps and each withheld fix scored."""
    withhold = ho is not None
    est = _Probe(cfg)
    handle = est.handle
    g = cfg.gps
    held: list[tuple[float, float]] = []  # (NLL, squared distance) per withheld fix
    sig_pos = sig_yaw = 0.0
    n_pose = 0
    start: float | None = None  # first window's start, once calibrated
    for m in decoded.messages:
        kind = type(m)
        if withhold and (kind is GpsFix or kind is GpsEpoch):
            assert ho is not None
            if start is None and est.calibrated:
                start = m.t + ho.settle_s
            if start is not None and m.t >= start and (m.t - start) % ho.every_s < ho.horizon_s:
                if isinstance(m, GpsFix) and est.initialised and est._fix_problem(m) is None:
                    held.append(_predict_withheld(est, m, g.delay_s))
                continue
        pose = handle(m)
        if pose is not None and pose.calibrated:
            c = pose.cov
            sig_pos += math.sqrt(max(0.5 * (c[0] + c[4]), 0.0))
            sig_yaw += math.sqrt(max(c[8], 0.0))
            n_pose += 1
    return est, held, sig_pos, sig_yaw, n_pose


def _predict_withheld(est: Estimator, m: GpsFix, delay_s: float) -> tuple[float, float]:
    """Score the filter's prediction of a fix it is not given, at the fix's epoch."""
    frame = est.frame
    assert frame is not None  # initialised implies a frame
    zx, zy = frame.to_local(m.lat, m.lon, m.alt)
    sigma, _ = est.fix_sigma(m)
    floor, fraction, _ = est._regime(m)  # the white part exactly as on_fix splits it
    var = sigma * sigma
    r_white = max((1.0 - fraction) * var, floor**2)
    ekf = est.ekf
    later = est.history.events_after(m.t - delay_s)
    now = None
    if later:  # the state just before the first odometry step after the epoch
        now = ekf.copy_state()
        ekf.restore(later[0].snapshot)
    nis, logdet = fix_likelihood(est, zx, zy, r_white)
    s = ekf.s
    l1 = ekf.l1
    dx = zx - (s[IX] + l1 * math.cos(s[IYAW]) + s[IBX])
    dy = zy - (s[IY] + l1 * math.sin(s[IYAW]) + s[IBY])
    if now is not None:
        ekf.restore(now)
    return _nll(nis, logdet), dx * dx + dy * dy


def _result(
    objective: str,
    est: _Probe,
    held: list[tuple[float, float]],
    sig_pos: float,
    sig_yaw: float,
    n_pose: int,
) -> Score:
    c = est.stats
    terms = est.innovation_terms
    innov = [_nll(min(nis, NIS_CAP), ld) for nis, ld in terms]
    fused = [nis for nis, _ in terms if nis <= est.cfg.gps.gate_nis]
    sc = Score(
        objective=objective,
        value=math.nan,
        scored=0,
        holdout_nll=float(np.mean([h[0] for h in held])) if held else math.nan,
        holdout_rms_m=math.sqrt(float(np.mean([h[1] for h in held]))) if held else math.nan,
        innovation_nll=float(np.mean(innov)) if innov else math.nan,
        mean_nis=float(np.mean(fused)) if fused else math.nan,
        sigma_pos_m=sig_pos / n_pose if n_pose else math.nan,
        sigma_heading_deg=math.degrees(sig_yaw / n_pose) if n_pose else math.nan,
        fixes_used=c.get("fixes_used", 0),
        fixes_rejected=c.get("fixes_rejected", 0),
        calibrated=est.calibrated,
        sigma_sources={
            k.removeprefix("fix_sigma_from_"): v
            for k, v in c.items()
            if k.startswith("fix_sigma_from_")
        },
    )
    if objective == "holdout":
        sc.value, sc.scored = sc.holdout_nll, len(held)
    else:
        sc.value, sc.scored = sc.innovation_nll, len(innov)
    if not math.isfinite(sc.value):
        sc.value = math.inf
    return sc


def combine(scores: list[Score]) -> float:
    """The objective over several logs: the mean per scored fix."""
    n = sum(s.scored for s in scores)
    if n == 0 or any(not math.isfinite(s.value) for s in scores if s.scored):
        return math.inf
    return sum(s.value * s.scored for s in scores) / n
