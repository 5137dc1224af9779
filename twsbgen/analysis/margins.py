"""Loop margins: each loop broken at one point (:class:`Loop`), measured four ways.

python-control ``stability_margins``, the crossings on a dense frequency grid
(:func:`frequency_margins`), the exact stable range of the loop gain from eigenvalues
(:func:`gain_range`), the disk margin (:func:`disk_margins`) and the Nyquist count, combined by
:func:`loop_margins`, which also flags the ``stability_margins`` values no other method confirms
(:func:`spurious_margins`). Also gives :func:`json_float` (its home is twsbgen.jsonable) and
:func:`float_from_json`, the JSON form of a float (inf as "inf", nan as null) and back.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .feedback import LinearFeedback
from .linear import Linearisation
from .lqr import LQRDesign
from ..jsonable import json_float
from .poles import is_stable

__all__ = ["GAIN_LIMIT", "Loop", "cascade_loops", "lqr_loops", "gain_range", "frequency_response",
           "frequency_margins", "disk_omega", "disk_margins", "loop_margins", "json_float",
           "float_from_json", "spurious_margins"]

GAIN_LIMIT = 1e6                # loop-gain factors beyond this (120 dB) count as an infinite margin


@dataclass
class Loop:
    """A loop broken at one point with the others closed: L = ss(A, B, C, 0) in python-control's
    negative-feedback convention (closing the loop gives A - B C). ``period`` None: continuous."""
    name: str
    where: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    period: float | None = None

    def system(self):
        import control
        return control.ss(self.A, self.B, self.C, np.zeros((1, 1)), 0 if self.period is None else self.period)

    def closed(self, gain=1.0):
        return self.A - gain * self.B @ self.C

    def stable_with_gain(self, gain):
        return is_stable(np.linalg.eigvals(self.closed(gain)), self.period is not None)


def cascade_loops(lin: Linearisation, fb: LinearFeedback, discrete=False):
    """The three break points of the cascade (u_c = inner z + inner_ref pitch_ref, pitch_ref = outer z).

    - plant input: the common command (every feedback path passes here);
    - pitch loop: the inner feedback torque broken, the position loop closed;
    - position loop: the pitch reference broken, the pitch loop closed.
    """
    A, B = (lin.Ard, lin.Brd) if discrete else (lin.Ar, lin.Br)
    period = lin.period if discrete else None
    outer_closed = A + B * fb.inner_ref @ fb.outer
    inner_closed = A + B @ fb.inner
    return [
        Loop("plant input", "common command u_c, both loops broken there", A, B, -fb.K, period),
        Loop("pitch loop", "inner feedback torque, position loop closed", outer_closed, B, -fb.inner, period),
        Loop("position loop", "pitch reference, pitch loop closed", inner_closed, B * fb.inner_ref,
             -fb.outer, period),
    ]


def lqr_loops(design: LQRDesign, discrete=False, period=None):
    A, B = (design.Ad, design.Bd) if discrete else (design.A, design.B)
    return [Loop("plant input", "common command u_c", A, B, design.K, period if discrete else None)]


def gain_range(loop: Loop, low=1e-4, high=GAIN_LIMIT, points=241):
    """The interval (k_min, k_max) of loop gains k around 1 for which the closed loop A - k B C is
    stable, from the eigenvalues (an exact gain margin, free of frequency gridding).

    k_min = 0 when the loop stays stable down to ``low``; k_max = inf when stable up to ``high``.
    Returns None when the nominal loop (k = 1) is unstable.
    """
    if not loop.stable_with_gain(1.0):
        return None

    def edge(inside, outside):
        for _ in range(60):
            mid = math.sqrt(inside * outside)
            if loop.stable_with_gain(mid):
                inside = mid
            else:
                outside = mid
        return inside

    def boundary(grid, never):
        """The stability edge between the first unstable gain of ``grid`` and the one before."""
        for prev, k in zip(grid[:-1], grid[1:]):
            if not loop.stable_with_gain(k):
                return edge(prev, k)
        return never

    k_max = boundary(np.logspace(0, math.log10(high), points), math.inf)
    k_min = boundary(np.logspace(0, math.log10(low), points), 0.0)
    return k_min, k_max


def _db(k):
    if k is None:
        return None
    if k == 0:
        return -math.inf
    return 20 * math.log10(k) if math.isfinite(k) else math.inf


def frequency_response(loop: Loop, omega):
    """L at s = j omega (continuous) or z = exp(j omega T) (discrete); omega in rad/s."""
    A, B, C = loop.A, loop.B, loop.C
    omega = np.asarray(omega, float)
    pts = np.exp(1j * omega * loop.period) if loop.period is not None else 1j * omega
    resolvent = pts[:, None, None] * np.eye(len(A)) - A
    rhs = np.broadcast_to(B.astype(complex), (len(pts),) + B.shape)
    return (C @ np.linalg.solve(resolvent, rhs))[:, 0, 0]


def _crossings(f, omega, values):
    """Refined roots (bisection in omega) of the real function f where ``values`` changes sign."""
    out = []
    sign = np.sign(values)
    for i in np.nonzero(sign[:-1] * sign[1:] < 0)[0]:
        lo, hi, flo = omega[i], omega[i + 1], values[i]
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            fm = f(mid)
            if np.sign(fm) == np.sign(flo):
                lo, flo = mid, fm
            else:
                hi = mid
        out.append(math.sqrt(lo * hi))
    return out


def frequency_margins(loop: Loop, points=6000):
    """Every gain and phase crossover of L on a dense logarithmic grid, refined by bisection.

    Grid: 1e-4 .. 1e5 rad/s (continuous) or 1e-4 .. pi/T (discrete, the Nyquist frequency
    included as an end point). Returns
    gain_crossovers: [(omega, lag, lead)] where |L| = 1, with the phase lag and lead (deg) that
    would bring L onto -1 there; phase_crossovers: [(omega, k)] where L is real and negative,
    k = -1/L the loop gain that puts it on -1 (an end point at omega = 0 only when L(0) is finite);
    pm: the smallest lag or lead (deg) and which; gm_low, gm_high: the nearest k below and above 1.
    """
    top = math.pi / loop.period if loop.period is not None else 1e5
    omega = np.logspace(-4, math.log10(top), points)
    if loop.period is not None:
        omega[-1] = top * (1 - 1e-12)
    H = frequency_response(loop, omega)

    def at(w):
        return frequency_response(loop, np.array([w]))[0]

    def mag(w):
        return abs(at(w)) - 1

    def imag(w):
        return at(w).imag

    gain_cross = []
    for w in _crossings(mag, omega, np.abs(H) - 1):
        phase = math.degrees(np.angle(at(w)))
        lag = (phase + 180) % 360
        gain_cross.append((w, lag, (360 - lag) % 360))
    phase_cross = []
    for w in _crossings(imag, omega, H.imag):
        value = at(w)
        if value.real < 0:
            phase_cross.append((w, -1 / value.real))
    # End points where L is real: omega = 0 (when L(0) is finite) and, discrete, the Nyquist frequency.
    I = np.eye(len(loop.A))
    dc_matrix = I - loop.A if loop.period is not None else -loop.A
    ends = []
    if np.linalg.cond(dc_matrix) < 1e12:
        ends.append((0.0, (loop.C @ np.linalg.solve(dc_matrix, loop.B)).item()))
    if loop.period is not None:
        ends.append((top, (loop.C @ np.linalg.solve(-I - loop.A, loop.B)).item()))
    for w, value in ends:
        if value < 0:
            phase_cross.append((w, -1 / value))
    # A loop gain beyond 1e6 (120 dB) to reach -1 is no margin worth the name: treated as infinite.
    phase_cross = [(w, k) for w, k in phase_cross if k <= GAIN_LIMIT]
    pm, side = math.inf, None
    for _, lag, lead in gain_cross:
        if lag < pm:
            pm, side = lag, "lag"
        if lead < pm:
            pm, side = lead, "lead"
    below = [k for _, k in phase_cross if k < 1]
    above = [k for _, k in phase_cross if k > 1]
    return {"gain_crossovers": [[json_float(w), json_float(lag), json_float(lead)] for w, lag, lead in gain_cross],
            "phase_crossovers": [[json_float(w), json_float(k)] for w, k in phase_cross],
            "pm_deg": json_float(pm), "pm_side": side,
            "gm_low": json_float(max(below)) if below else 0.0,
            "gm_high": json_float(min(above)) if above else "inf"}


def disk_omega(loop: Loop):
    """The disk margin's grid (rad/s): 4000 points from 1e-4 to 1e5, or to just below the
    Nyquist frequency of a sampled loop."""
    top = math.pi / loop.period if loop.period is not None else 1e5
    return np.logspace(-4, math.log10(top) - (1e-9 if loop.period is not None else 0), 4000)


def disk_margins(loop: Loop, omega=None):
    """(alpha, gain margin dB, phase margin deg): python-control's ``disk_margins`` (balanced,
    skew 0, SISO), its per-frequency formulas applied to |S - 1/2| with S = 1 / (1 + L) over the
    whole grid at once. python-control evaluates the frequency response point by point in
    Python (0.12 s a loop, a quarter of an analyze); a test checks the two agree."""
    omega = disk_omega(loop) if omega is None else np.asarray(omega, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = 1.0 / np.abs(1.0 / (1.0 + frequency_response(loop, omega)) - 0.5)
        gamma_min = (1 - 0.5 * alpha) / (1 + 0.5 * alpha)
        gamma_max = (1 + 0.5 * alpha) / (1 - 0.5 * alpha)
        gm = 20 * np.log10(np.minimum(1 / gamma_min, gamma_max))
        gm[np.isnan(gm)] = math.inf
        cos = (1 + gamma_min * gamma_max) / (gamma_min + gamma_max)
        pm = np.where(np.abs(cos) >= 1.0, math.inf, np.rad2deg(np.arccos(np.clip(cos, -1, 1))))
        pm[np.isinf(gamma_max)] = 90.0
    return float(alpha.min()), float(gm.min()), float(pm.min())


def loop_margins(loop: Loop) -> dict:
    """Margins of one loop, four ways (docs/analysis.md explains each).

    stability_margins: python-control's SISO margins, every crossing (returnall) and the ones
    it picks, gm as a ratio (< 1 is a lower margin: the loop goes unstable when the gain drops);
    frequency: the crossings found on a dense grid (:func:`frequency_margins`);
    gain_range: the stable interval of the loop gain from the eigenvalues of A - k B C;
    disk: the balanced disk margin (:func:`disk_margins`): alpha, the gain interval and the
    phase (deg) it guarantees together; nyquist: encirclements N of -1, open-loop unstable poles
    P, Z = N + P closed-loop unstable poles. spurious: the stability_margins values that no
    other method finds (a gain margin at a crossing that is not there, e.g. at omega = 0 where
    the double integrator makes |L| infinite).
    """
    import control
    sys = loop.system()
    discrete = loop.period is not None
    out = {"loop": loop.name, "where": loop.where, "discrete": discrete}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(sys)
        gms, pms, _, wpcs, wgcs, _ = control.stability_margins(sys, returnall=True)
        # A phase crossover where |L| < 1 / GAIN_LIMIT is where a numerically tiny imaginary
        # part of L changes sign (at omega ~ 0 for a double integrator): found by one machine's
        # arithmetic and not by another's, and no margin (infinite, by GAIN_LIMIT). Left out.
        crossings = [(g, w) for g, w in zip(np.atleast_1d(gms), np.atleast_1d(wpcs))
                     if not (math.isfinite(g) and g > GAIN_LIMIT)]
        out["stability_margins"] = {
            "gm": json_float(gm), "pm_deg": json_float(pm), "w_gm": json_float(wpc), "w_pm": json_float(wgc),
            "all_gm": [json_float(g) for g, _ in crossings],
            "all_w_gm": [json_float(w) for _, w in crossings],
            "all_pm_deg": [json_float(v) for v in np.atleast_1d(pms)],
            "all_w_pm": [json_float(v) for v in np.atleast_1d(wgcs)],
        }
        out["frequency"] = frequency_margins(loop)
        rng = gain_range(loop)
        out["gain_range"] = None if rng is None else {
            "k_min": json_float(rng[0]), "k_max": json_float(rng[1]),
            "low_db": json_float(_db(rng[0])), "high_db": json_float(_db(rng[1]))}
        dm, dgm, dpm = disk_margins(loop)
        gamma_min = (1 - dm / 2) / (1 + dm / 2)
        gamma_max = (1 + dm / 2) / (1 - dm / 2) if dm < 2 else math.inf
        out["disk"] = {"alpha": json_float(dm), "gain_interval": [json_float(gamma_min), json_float(gamma_max)],
                       "gm_db": json_float(float(dgm)), "pm_deg": json_float(float(dpm))}
        poles = np.linalg.eigvals(loop.A)
        P = int(np.sum(np.abs(poles) > 1 + 1e-9)) if discrete else int(np.sum(poles.real > 1e-9))
        try:
            count = int(round(float(control.nyquist_response(sys, warn_encirclements=False,
                                                             warn_nyquist=False).count)))
            out["nyquist"] = {"N": count, "P": P, "Z": count + P}
        except Exception as exc:  # pragma: no cover - reported, not fatal
            out["nyquist"] = {"N": None, "P": P, "Z": None, "error": str(exc)}
    out["spurious"] = spurious_margins(out)
    return out


def float_from_json(v):
    """Back from json_float: "inf" -> inf, None -> nan."""
    if v is None:
        return math.nan
    if isinstance(v, str):
        return math.inf if v == "inf" else -math.inf
    return float(v)


def spurious_margins(m):
    """stability_margins values that neither the eigenvalue gain range nor the grid confirms.

    A gain margin is confirmed when it is within 1 % of a phase crossover of the grid or of an
    end of the eigenvalue range; a phase margin when |pm| is within 0.5 deg of the lag or lead
    at one of the grid's gain crossovers.
    """
    sm, fr, rng = m["stability_margins"], m["frequency"], m["gain_range"]
    ks = [k for _, k in fr["phase_crossovers"]]
    if rng is not None:
        ks += [float_from_json(rng["k_min"]), float_from_json(rng["k_max"])]
    ks = [k for k in ks if k and math.isfinite(k)]
    bad = []
    for g, w in zip(sm["all_gm"], sm["all_w_gm"]):
        g = float_from_json(g)
        if math.isfinite(g) and g <= GAIN_LIMIT and not any(abs(g - k) <= 0.01 * k for k in ks):
            bad.append({"kind": "gain margin", "value": json_float(g), "omega": w})
    angles = [a for _, lag, lead in fr["gain_crossovers"] for a in (lag, lead)]
    for p, w in zip(sm["all_pm_deg"], sm["all_w_pm"]):
        p = float_from_json(p)
        if math.isfinite(p) and not any(abs(abs(p) - a) <= 0.5 for a in angles):
            bad.append({"kind": "phase margin", "value": json_float(p), "omega": w})
    return bad
