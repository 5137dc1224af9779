"""Stability with margins: the figures of a sampled loop and the requirement they must meet.

A loop that is stable at upright but loses stability with one period of delay or a 2x gain error
is no controller a robot can use, so `analyze --require-stable` and `tune` judge a law's linear
form by :class:`MarginRequirement` (gain margin both ways, phase margin, delay margin, slowest
mode), checked at the control period with the loop broken at the wheel command (the common
command u_c: every feedback path passes there, and a motor's gain error or the firmware's
delay enters there). :func:`loop_figures` measures many loops at once (tune scores a
population; analyze one controller), from their own eigenvalues and frequency responses:

- gain range (k_min, k_max): the stable interval of the loop gain k in A - k B C around 1, from
  eigenvalues (scanned on a geometric grid, then bisected);
- phase margin (deg): the smallest phase lag or lead that puts L(e^{j w T}) on -1 at a gain
  crossover |L| = 1, found on a dense grid up to the Nyquist frequency and interpolated;
- delay margin (periods): the smallest lag / (w T) over the gain crossovers, the extra delay at
  which a closed-loop pole reaches the unit circle (infinite without a crossover), and the
  exact spectral radius with one extra period of delay (state augmented by the held command);
- slowest mode: the closed-loop pole of largest |z|, as a time constant tau = -T / ln|z| (s),
  its damping ratio and frequency (Hz) from s = ln(z) / T.

twsbgen.analysis.margins reports the same loops four ways for the reader (python-control's
margins, disk margins, Nyquist); this module is what the verdicts use.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import TwsbError

__all__ = ["MarginRequirement", "DEFAULT_REQUIREMENT", "loop_figures", "plant_input_figures",
           "figures_row"]

GAIN_LIMIT = 1e6            # loop-gain factors beyond this count as an infinite margin (120 dB)
GRID = 3000                 # frequency points from 1e-3 rad/s to the Nyquist frequency


@dataclass(frozen=True)
class MarginRequirement:
    """What stable with margins means (the loop broken at the wheel command, sampled).

    gain_low, gain_high: the loop stays stable for every loop-gain factor in [gain_low,
    gain_high] (a motor or battery off by that factor); phase_deg: phase margin, lag and lead
    (deg); delay_periods: extra delay the loop tolerates (control periods); time_constant: the
    slowest closed-loop mode's time constant (s) at most this (a mode that rings for a minute is
    not balance).
    """
    gain_low: float = 0.5
    gain_high: float = 2.0
    phase_deg: float = 30.0
    delay_periods: float = 1.0
    time_constant: float = 0.5

    KEYS = {"gain": "gain_low:gain_high", "phase": "phase_deg", "delay": "delay_periods",
            "tau": "time_constant"}

    def __post_init__(self):
        ok = (0 < self.gain_low <= 1 <= self.gain_high and 0 <= self.phase_deg < 180
              and 0 <= self.delay_periods < math.inf and 0 < self.time_constant < math.inf)
        if not ok:
            raise TwsbError(f"margin requirement {self.text()}: need 0 < gain low <= 1 <= gain "
                            "high, phase >= 0 deg, delay >= 0 periods, tau > 0 s")

    @classmethod
    def parse(cls, text: str) -> "MarginRequirement":
        """From 'gain=0.5:2,phase=30,delay=1,tau=0.5' (any subset; the rest default)."""
        values = {}
        for item in filter(None, (p.strip() for p in text.split(","))):
            key, sep, value = item.partition("=")
            key = key.strip()
            try:
                if not sep or key not in cls.KEYS:
                    raise ValueError
                if key == "gain":
                    low, high = value.split(":")
                    values["gain_low"], values["gain_high"] = float(low), float(high)
                else:
                    values[cls.KEYS[key]] = float(value)
            except ValueError:
                raise TwsbError(f"--require-margins: cannot read '{item}' (expected "
                                "gain=LOW:HIGH, phase=DEG, delay=PERIODS, tau=SECONDS)") from None
        return cls(**values)

    def text(self) -> str:
        return (f"gain={self.gain_low:g}:{self.gain_high:g},phase={self.phase_deg:g},"
                f"delay={self.delay_periods:g},tau={self.time_constant:g}")

    def as_dict(self) -> dict:
        return asdict(self)

    def shortfalls(self, fig: dict) -> list[str]:
        """What one loop's figures (:func:`figures_row`) miss, in words ([] when it meets it)."""
        if not fig["stable"]:
            return [f"unstable (spectral radius {fig['radius']:.6g})"]
        out = []
        if fig["k_min"] > self.gain_low or fig["k_max"] < self.gain_high:
            out.append(f"stable for loop gain x{_g(fig['k_min'])} to x{_g(fig['k_max'])}, "
                       f"not x{self.gain_low:g} to x{self.gain_high:g}")
        if fig["phase_deg"] < self.phase_deg:
            out.append(f"phase margin {fig['phase_deg']:.3g} deg < {self.phase_deg:g}")
        if fig["delay_periods"] < self.delay_periods:
            out.append(f"delay margin {fig['delay_periods']:.3g} periods < {self.delay_periods:g}")
        if fig["time_constant"] > self.time_constant:
            out.append(f"slowest mode tau {_g(fig['time_constant'])} s > {self.time_constant:g} "
                       f"(damping {fig['damping']:.2g}, {fig['frequency_hz']:.3g} Hz)")
        return out

    def meets(self, figs: dict) -> np.ndarray:
        """(S,) bool: each loop of :func:`loop_figures`'s arrays meets the requirement."""
        return (figs["stable"] & (figs["k_min"] <= self.gain_low) & (figs["k_max"] >= self.gain_high)
                & (figs["phase_deg"] >= self.phase_deg) & (figs["delay_periods"] >= self.delay_periods)
                & (figs["time_constant"] <= self.time_constant))

    def deficit(self, figs: dict) -> np.ndarray:
        """(S,) >= 0: how far each loop is from the requirement (0 when it meets it), a sum of
        relative shortfalls that tune uses to rank the loops that miss it among themselves."""
        def short(have, need):
            return np.clip((need - have) / need, 0, None) if need > 0 else np.zeros_like(have)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = (short(self.gain_low / np.maximum(figs["k_min"], 1e-300), 1.0)
                 + short(np.minimum(figs["k_max"], GAIN_LIMIT), self.gain_high)
                 + short(figs["phase_deg"], self.phase_deg)
                 + short(np.minimum(figs["delay_periods"], 1e3), self.delay_periods)
                 + short(self.time_constant / np.minimum(figs["time_constant"], 1e9), 1.0))
        unstable = 5.0 + np.clip(figs["radius"] - 1, 0, 1e3)     # below every stable loop
        d = np.where(figs["stable"], np.nan_to_num(d), unstable)
        return np.where(self.meets(figs), 0.0, np.maximum(d, 1e-12))


DEFAULT_REQUIREMENT = MarginRequirement()


def _g(v):
    return "inf" if not math.isfinite(v) else f"{v:.3g}"


def _radius(M):
    return np.max(np.abs(np.linalg.eigvals(M)), axis=-1)


def _poly(roots):
    """Real coefficients (S, n + 1), leading 1, of the monic polynomials with ``roots`` (S, n)."""
    c = np.zeros(roots.shape[:-1] + (roots.shape[-1] + 1,), complex)
    c[..., 0] = 1
    for j in range(roots.shape[-1]):
        c[..., 1:j + 2] = c[..., 1:j + 2] - roots[..., j:j + 1] * c[..., 0:j + 1]
    return c.real


def _schur_stable(p):
    """(...,) bool: every root of the real polynomials p (..., n + 1), leading coefficient
    first, lies inside the unit circle (the Schur-Cohn-Jury recursion: each reflection
    coefficient a_m / a_0 of magnitude below 1)."""
    p = np.array(p, float)
    ok = np.ones(p.shape[:-1], bool)
    for m in range(p.shape[-1] - 1, 0, -1):
        with np.errstate(divide="ignore", invalid="ignore"):
            k = p[..., m] / p[..., 0]
        ok &= np.abs(k) < 1
        p = p[..., :m] - k[..., None] * p[..., m:0:-1]
    return ok


# the gain edges' scans: up to GAIN_LIMIT and down to 1e-4, 24 geometric steps each
_GAIN_GRIDS = np.stack([np.geomspace(1.0, far, 25) for far in (GAIN_LIMIT, 1e-4)])
_GAIN_GRIDS.flags.writeable = False
_FRACTIONS = np.linspace(0, 1, 9)[1:-1]     # each round splits the bracketing step in 8


def _gain_edges(A0, closed_poles, shared=False):
    """(k_min, k_max) (S,) of the stable interval of k in A0 - k B C around k = 1 (k = 1
    assumed stable; the caller masks the rest): a geometric scan to GAIN_LIMIT and to 1e-4 (24
    steps each), then three rounds that split the bracketing step in 8 (a relative precision of
    about 1e-3). The characteristic polynomial of A0 - k B C is a + k (c - a), a and c those of
    A0 and A0 - B C (C's rank is 1), so each gain is a Schur-Cohn test of a polynomial, not an
    eigenvalue problem. ``shared``: every loop has the one plant A0[0] (tune's generations):
    its polynomial is computed once, the same bits. Both directions are tested in one array
    at each step (every test is elementwise: the bits of one direction at a time)."""
    S = len(closed_poles)
    n = A0.shape[-1]
    a = (np.broadcast_to(_plant_polynomial(np.ascontiguousarray(A0[0]).tobytes(), n), (S, n + 1))
         if shared else _poly(np.linalg.eigvals(A0)))
    d = _poly(closed_poles) - a
    grids, nevers = _GAIN_GRIDS, (math.inf, 0.0)

    def stable(k, rows):      # k (len(rows), P) -> (len(rows), P): stable at each gain
        return _schur_stable(a[rows][:, None] + k[..., None] * d[rows][:, None])

    # rows 0..S-1 scan up (to GAIN_LIMIT), S..2S-1 down (to 1e-4)
    loops = np.r_[np.arange(S), np.arange(S)]
    ok = stable(np.repeat(grids, S, axis=0), loops)
    ok[:, 0] = True
    first_bad = np.argmax(~ok, axis=1)            # 0 where every gain is stable
    edge = np.repeat(np.array(nevers), S)
    bracketed = np.nonzero(~ok.all(axis=1))[0]
    if bracketed.size:
        grid = grids[bracketed // S]
        at = np.arange(len(bracketed))
        inside, outside = grid[at, first_bad[bracketed] - 1], grid[at, first_bad[bracketed]]
        for _ in range(3):
            points = inside[:, None] * (outside / inside)[:, None] ** _FRACTIONS
            inner = stable(points, loops[bracketed])
            count = np.argmin(np.column_stack([inner, np.zeros(len(bracketed), bool)]), axis=1)
            lo = np.where(count > 0, points[at, np.maximum(count - 1, 0)], inside)
            hi = np.where(count < len(_FRACTIONS),
                          points[at, np.minimum(count, len(_FRACTIONS) - 1)], outside)
            inside, outside = lo, hi
        edge[bracketed] = inside
    return edge[S:], edge[:S]


@functools.lru_cache(maxsize=8)
def _plant_polynomial(A0, n):
    """_poly of the eigenvalues of the plant A0 (n x n, as bytes: a cache key), kept: tune's
    generations share one plant. Read-only."""
    a = _poly(np.linalg.eigvals(np.frombuffer(A0).reshape(n, n)))
    a.flags.writeable = False
    return a


def _shared(A0):
    """Whether the S plants of A0 (S, n, n) are one: a broadcast view, or equal matrices."""
    return A0.strides[0] == 0 or bool(np.all(A0 == A0[0]))


def loop_figures(A0, B, C, period: float) -> dict:
    """The figures of S sampled loops L = C (zI - A0)^-1 B closed as A0 - B C.

    A0: (n, n) shared or (S, n, n); B: (n, 1) or (S, n, 1); C: (S, 1, n). Returns arrays (S,):
    stable, radius, k_min, k_max (loop-gain factors; NaN when unstable), phase_deg (inf
    without a gain crossover), delay_periods (inf without one), radius_delayed (one extra
    period), time_constant (s, inf when unstable), damping, frequency_hz (of the slowest mode).
    """
    C = np.asarray(C, float)
    S, n = C.shape[0], C.shape[-1]
    A0 = np.broadcast_to(np.asarray(A0, float), (S, n, n))
    B = np.broadcast_to(np.asarray(B, float), (S, n, 1))
    closed = A0 - B @ C
    z = np.linalg.eigvals(closed)
    radius = np.max(np.abs(z), axis=-1)
    stable = radius < 1
    slow = np.take_along_axis(z, np.argmax(np.abs(z), axis=-1)[:, None], axis=-1)[:, 0]
    s = np.log(slow.astype(complex)) / period
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(stable, -1 / s.real, math.inf)
        damping = np.where(np.abs(s) > 0, -s.real / np.abs(s), 1.0)
    one_plant = S > 0 and _shared(A0)
    k_min, k_max = _gain_edges(A0, z, one_plant)
    k_min, k_max = np.where(stable, k_min, np.nan), np.where(stable, k_max, np.nan)

    # frequency response on a grid up to the Nyquist frequency; (zI - A0)^-1 B once when A0 is shared
    omega = _frequencies(period)
    shared = np.asarray(A0[0] if S else A0).copy()
    if one_plant and np.all(B == B[0]):
        # (zI - A0)^-1 B of the one plant: kept, tune asks for it every generation; L = C G
        # summed term by term in the real and imaginary planes (einsum's sum, its bits, faster)
        G_re, G_im = _shared_response(shared.tobytes(), np.ascontiguousarray(B[0]).tobytes(), n,
                                      period)
        L = np.empty((S, len(omega)), complex)
        for plane, G in ((L.real, G_re), (L.imag, G_im)):
            total = C[:, 0, 0, None] * G[0]
            for j in range(1, n):
                total = total + C[:, 0, j, None] * G[j]
            plane[...] = total
    else:
        zs = np.exp(1j * omega * period)
        G = np.linalg.solve(zs[None, :, None, None] * np.eye(n) - A0[:, None],
                            B[:, None].astype(complex))
        L = np.einsum("sij,swjk->sw", C, G)
    phase_deg, delay = _crossings(L, omega, period)
    # one extra period of delay, exactly: the command computed from x_k reaches the plant at k + 1
    aug = np.zeros((S, n + 1, n + 1))
    aug[:, :n, :n], aug[:, :n, n:], aug[:, n:, :n] = A0, B, -C
    nan_unstable = np.where(stable, 1.0, np.nan)
    return {"stable": stable, "radius": radius, "k_min": k_min, "k_max": k_max,
            "phase_deg": phase_deg * nan_unstable, "delay_periods": delay * nan_unstable,
            "radius_delayed": _radius(aug), "time_constant": tau, "damping": damping,
            "frequency_hz": np.abs(s.imag) / (2 * math.pi)}


@functools.lru_cache(maxsize=8)
def _frequencies(period):
    """The GRID frequencies (rad/s) of the margins: 1e-3 rad/s to just below Nyquist (kept:
    read-only, tune asks for them every generation)."""
    omega = np.geomspace(1e-3, math.pi / period * (1 - 1e-9), GRID)
    omega.flags.writeable = False
    return omega


def _crossings(L, omega, period):
    """(phase_deg, delay_periods) (S,) of S loops' responses L (S x len(omega)): at each gain
    crossover |L| = 1 between two grid points (log|L| interpolated linearly in log frequency,
    L linearly), the phase lag or lead to -1 and that lag over w T; the smallest of each over
    a loop's crossovers (inf without one). Elementwise in numpy with the grid's frequency
    factor through libm's pow, one crossing at a time's bits."""
    S = len(L)
    phase_deg = np.full(S, math.inf)
    delay = np.full(S, math.inf)
    # |L|^2 clear of 1 on both sides of a step (by far more than its rounding) rules a
    # crossover out; log|L| is taken on the other steps alone, with its bits on the whole grid
    square = L.real * L.real + L.imag * L.imag
    above, below = square > 1 + 1e-9, square < 1 - 1e-9
    si, wi = np.nonzero(~((above[:, :-1] & above[:, 1:]) | (below[:, :-1] & below[:, 1:])))
    mag = np.log(np.maximum(np.abs(np.stack([L[si, wi], L[si, wi + 1]])), 1e-300))
    crossing = np.sign(mag[0]) * np.sign(mag[1]) < 0
    si, wi, (m0, m1) = si[crossing], wi[crossing], mag[:, crossing]
    if si.size == 0:
        return phase_deg, delay
    f = m0 / (m0 - m1)
    w = omega[wi] * np.array([math.pow(r, e) for r, e in zip(
        (omega[wi + 1] / omega[wi]).tolist(), f.tolist())])
    L0, L1 = L[si, wi], L[si, wi + 1]
    re = L0.real + f * (L1.real - L0.real)
    im = L0.imag + f * (L1.imag - L0.imag)
    lag = (np.arctan2(im, re) * (180.0 / math.pi) + 180) % 360
    np.minimum.at(phase_deg, si, np.minimum(lag, 360 - lag))
    np.minimum.at(delay, si, lag * (math.pi / 180.0) / (w * period))
    return phase_deg, delay


@functools.lru_cache(maxsize=8)
def _shared_response(A0, B, n, period):
    """(zI - A0)^-1 B on the frequency grid, A0 and B as bytes (a cache key): its real and
    imaginary parts, each n x GRID."""
    A0 = np.frombuffer(A0).reshape(n, n)
    B = np.frombuffer(B).reshape(n, 1)
    zs = np.exp(1j * _frequencies(period) * period)
    G = np.linalg.solve(zs[:, None, None] * np.eye(n) - A0, np.broadcast_to(B, (GRID, n, 1)))
    return np.ascontiguousarray(G[:, :, 0].real.T), np.ascontiguousarray(G[:, :, 0].imag.T)


def plant_input_figures(lin, K, period=None) -> dict:
    """:func:`loop_figures` of the sampled reduced plant (lin.Ard, lin.Brd) with linear laws
    u_c = K z, K (S, 1, 4) or (1, 4), broken at the wheel command."""
    K = np.asarray(K, float).reshape(-1, 1, lin.Ard.shape[0])
    return loop_figures(lin.Ard, lin.Brd, -K, lin.period if period is None else period)


def figures_row(figs: dict, i: int = 0) -> dict:
    """Loop ``i`` of :func:`loop_figures`'s arrays as plain floats and a bool (JSON-ready
    apart from infinities: twsbgen.jsonable.json_float them)."""
    return {k: (bool(v[i]) if k == "stable" else float(v[i])) for k, v in figs.items()}
