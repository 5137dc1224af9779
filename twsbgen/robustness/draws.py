"""Running many closed loops: the seeded draws of a set of samples and their batched simulation.

This module owns :class:`DrawSet` (the values, plant parameter rows, delay groups and
per-scenario sensor noise of draws ``indices``, each from its own ``SeedSequence`` child keyed by
the global sample number), :class:`Batcher` (many runs of one ClosedLoop on one scenario through
the engine's cached batch calls, bit-identical to ``ClosedLoop.batch``), :class:`LoopCache`
(compiled closed loops per delay pair, Batchers per delay pair and scenario) and
:func:`simulate_draws`, which runs every draw of a DrawSet in every scenario (the paper's cases
and scenario files) for one controller: the batches of :func:`draw_batches` through
:func:`pipeline`, which keeps one batch in flight on a runner thread (a whole in-process
campaign puts all its chunks' batches in one pipeline: runner.run_campaign).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np

from ..errors import TwsbError
from .campaign import Campaign

__all__ = ["Batcher", "DrawSet", "LoopCache", "draw_batches", "pipeline", "simulate_draws"]


class Batcher:
    """Many runs of one ClosedLoop on one scenario, through the engine's cached batch calls.

    Equivalent to ``ClosedLoop.batch`` (the same ``batch_call``, the same metrics, bit for bit),
    with two differences that matter to a campaign: the scenario's inputs are computed once, and
    on CasADi's path a batch of B runs is cut into pieces of 256, 128, ..., 1 runs (B's binary
    digits), so the engine's per-count caches of mapped functions and output buffers hold at
    most nine sizes however many delay groups of however many draws a campaign makes. The
    vectorised kernel has no such caches and runs a batch in one call (small pieces left its
    threads waiting on each other and on the metrics between calls).
    """
    PIECE = 256

    def __init__(self, loop, scenario, threads: int = 1):
        self.loop, self.scenario, self.threads = loop, scenario, threads
        self.t, self.ref, self.xi, self.noise = loop.inputs(scenario)
        self.steps = len(self.t)
        self.carry0 = loop.initial_carry(scenario)
        self.has_disturbance = bool(self.xi.any())
        self.whole = loop.batch_kernel() is not None    # built now
        if not self.whole:
            loop.run_function(self.steps)   # CasADi's path: build (and JIT-compile) it now

    @classmethod
    def pieces(cls, count):
        """Sizes summing to ``count``: as many PIECE as fit, then powers of two, descending."""
        sizes = [cls.PIECE] * (count // cls.PIECE)
        rest = count % cls.PIECE
        bit = cls.PIECE // 2
        while bit:
            if rest & bit:
                sizes.append(bit)
            bit //= 2
        return sizes

    def __call__(self, cp_rows, p_rows, noise_rows=None, xi_scales=None, kind="squared"):
        """Run len(cp_rows) closed loops. cp_rows (B x ncp), p_rows (B x np), noise_rows
        (B x 6 x N) or None (the scenario's noise), xi_scales (B,) or None.

        Returns a dict of metric arrays (B,) as ``ClosedLoop.batch`` does, 'objective' of ``kind``.
        """
        return self.metrics(self.simulate(cp_rows, p_rows, noise_rows, xi_scales), kind)

    def simulate(self, cp_rows, p_rows, noise_rows=None, xi_scales=None):
        """The batch calls of :meth:`__call__` without the metrics: [(xis, Y)], one per piece
        (no Python runs while the kernel does, so another thread can compute metrics meanwhile)."""
        return self.start(cp_rows, p_rows, noise_rows, xi_scales, eager=False)()

    def start(self, cp_rows, p_rows, noise_rows=None, xi_scales=None, eager=True):
        """:meth:`simulate` begun (ClosedLoop.start_batch_call): a function that returns its
        pieces; the kernel's helper threads run them meanwhile."""
        cp_rows, p_rows = np.atleast_2d(cp_rows), np.atleast_2d(p_rows)
        count = len(cp_rows)
        if len(p_rows) != count:
            raise TwsbError("cp_rows and p_rows must have the same number of rows")
        if xi_scales is not None and (not self.has_disturbance or np.all(np.asarray(xi_scales) == 1.0)):
            xi_scales = None  # nothing to scale, or scaled by one: the shared input is the same
        parts, start = [], 0
        for size in [count] if self.whole else self.pieces(count):
            rows = slice(start, start + size)
            xis = [self.xi] * size if xi_scales is None else [self.xi * s for s in xi_scales[rows]]
            xi_in = self.xi if xi_scales is None else np.hstack(xis)
            noise_in = self.noise if noise_rows is None else np.hstack(list(noise_rows[rows]))
            Y = self.loop.start_batch_call(self.steps, size, self.threads,
                                           (self.carry0, self.ref, xi_in, noise_in,
                                            cp_rows[rows].T, p_rows[rows].T), eager=eager)
            parts.append((xis, Y))
            start += size
        return lambda: [(xis, Y()) for xis, Y in parts]

    def metrics(self, parts, kind="squared", objective_only=False):
        """The metrics of :meth:`simulate`'s pieces, as :meth:`__call__` returns them;
        ``objective_only`` (the squared objective): 'objective', 'fallen' and 'fall_time' alone,
        the same bits (ClosedLoop.runs_metrics' ranking without the limit-cycle test)."""
        lean = objective_only and kind == "squared"
        parts = [self.loop.runs_metrics(self.t, self.ref, xis, Y, kind=kind, ranking=lean,
                                        cycles=False) for xis, Y in parts]
        out = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
        if objective_only:
            return {k: out[k] for k in ("objective", "fallen", "fall_time")}
        # the campaign's tables are numeric: the verdict words stay with simulate
        return {k: v for k, v in out.items() if v.dtype != object}


class DrawSet:
    """The draws of samples ``indices`` of a campaign: values, plant rows, groups by delay."""

    def __init__(self, campaign: Campaign, nominal_p: np.ndarray, seed: int, indices):
        self.campaign, self.seed = campaign, seed
        self.indices = np.asarray(list(indices), dtype=int)
        draws = [campaign.draw(seed, int(i)) for i in self.indices]
        self.values = {v.name: np.array([d[v.name] for d in draws]) for v in campaign.variables}
        self.p_rows = np.tile(nominal_p, (len(draws), 1))
        for var in campaign.parameters:
            self.p_rows[:, campaign.parameter_index[var.name]] = self.values[var.name]
        self.torque_scale = self.values.get("torque_limit_scale", np.ones(len(draws)))
        self.xi_scale = self.values.get("disturbance_scale")
        self.delays = np.column_stack([self.values["measurement_delay"],
                                       self.values["actuation_delay"]]).astype(int)

    def __len__(self):
        return len(self.indices)

    def groups(self):
        """{(measurement_delay, actuation_delay): positions in this set}, sorted by delay."""
        out = {}
        for pos, (dm, da) in enumerate(self.delays):
            out.setdefault((int(dm), int(da)), []).append(pos)
        return {k: np.array(v) for k, v in sorted(out.items())}

    def noise(self, positions, run, steps, scenario):
        """(len(positions) x 6 x steps) measurement noise of these draws in ``run`` (a case or a
        scenario file's name, whose Scenario is ``scenario``), or None."""
        values = [{k: v[p] for k, v in self.values.items()} for p in positions]
        sigmas = [self.campaign.noise_sigma(v, scenario) for v in values]
        if all(s is None for s in sigmas):
            # no noise; explicit zeros for a noisy scenario, which would otherwise add its own
            return np.zeros((len(positions), 6, steps)) if scenario.has_noise else None
        out = np.zeros((len(positions), 6, steps))
        key = self.campaign.noise_key(run)
        for row, (p, sigma) in enumerate(zip(positions, sigmas)):
            if sigma is not None:
                ss = np.random.SeedSequence(self.seed, spawn_key=(int(self.indices[p]), 1, key))
                out[row] = np.random.default_rng(ss).standard_normal((6, steps)) * sigma[:, None]
        return out


class LoopCache:
    """ClosedLoops (JIT-compiled) per delay pair and Batchers per delay pair and scenario."""

    def __init__(self, model, controller, threads=1, compile=True):
        self.model, self.controller, self.threads, self.compile = model, controller, threads, compile
        self._loops, self._batchers = {}, {}

    def loop(self, dm=0, da=0):
        from ..simulate import ClosedLoop
        if (dm, da) not in self._loops:
            if self._loops:     # the law and numeric model of the first, built once
                loop = next(iter(self._loops.values())).with_delays(dm, da)
            else:
                loop = ClosedLoop(self.model, self.controller, compile=self.compile,
                                  measurement_delay=dm, actuation_delay=da)
            self._loops[(dm, da)] = loop
        return self._loops[(dm, da)]

    def batcher(self, dm, da, scenario):
        key = (dm, da, scenario)
        if key not in self._batchers:
            self._batchers[key] = Batcher(self.loop(dm, da), scenario, self.threads)
        return self._batchers[key]


def draw_batches(cache: LoopCache, draws: DrawSet, cases, cp=None, scenarios=None, kind="squared"):
    """The batches of :func:`simulate_draws` as a stream for :func:`pipeline`: a generator of
    (simulate, finish) pairs, one per case and delay group (simulate() runs the batch, finish
    takes its result and stores the metrics), returning a function that gives the metrics
    ({run: {metric: array (len(draws),)}}, in the order of ``draws``) once every finish ran."""
    base = cache.loop().control_parameters() if cp is None else np.asarray(cp, float)
    names = cache.loop().control_names
    cp_rows = np.tile(base, (len(draws), 1))
    cp_rows[:, names.index("torque_limit")] *= draws.torque_scale
    jobs = [(case, scenarios[case] if scenarios else draws.campaign.scenario_of(case), key, pos)
            for case in cases for key, pos in draws.groups().items()]
    out = {case: {} for case in cases}
    for case, scenario, (dm, da), pos in jobs:
        b = cache.batcher(dm, da, scenario)     # built on first use
        noise = draws.noise(pos, case, b.steps, scenario)
        xi = None if draws.xi_scale is None else draws.xi_scale[pos]

        def finish(parts, case=case, b=b, pos=pos):
            for key, values in b.metrics(parts, kind).items():
                out[case].setdefault(key, np.full(len(draws), np.nan))[pos] = values
        yield partial(b.simulate, cp_rows[pos], draws.p_rows[pos], noise, xi), finish
    return lambda: out


def pipeline(streams):
    """Run the batches of ``streams`` (generators of (simulate, finish) pairs, each returning a
    function of no arguments, as :func:`draw_batches`) with one batch always in flight.

    One thread runs the batches one after the other (in C, without the GIL) while this one
    prepares the next batch (its draws, Batcher and inputs: a stream's code between its
    yields) and finishes the one before (its metrics), so neither leaves a core idle; the
    batches of the next stream queue behind the last of the one before, so a chunk's start
    and end overlap the batches around them. Yields each stream's returned function's value,
    in order, once all its finishes ran. Which thread runs a batch changes no bit.
    """
    previous, ended = None, []
    with ThreadPoolExecutor(1, thread_name_prefix="twsb-draws") as runner:
        try:
            for stream in streams:
                for simulate, finish in _jobs(stream, ended):
                    batch = runner.submit(simulate)
                    if previous is not None:
                        previous[1](previous[0].result())
                    previous = (batch, finish)
                    # the streams that ended before this batch have all their finishes done
                    while ended:
                        yield ended.pop(0)()
            if previous is not None:
                previous[1](previous[0].result())
            while ended:
                yield ended.pop(0)()
        except BaseException:
            runner.shutdown(cancel_futures=True)   # Ctrl-C or an error: run no queued batch
            raise


def _jobs(stream, ended):
    """The (simulate, finish) pairs of ``stream``; its returned function goes to ``ended``."""
    ended.append((yield from stream))


def simulate_draws(cache: LoopCache, draws: DrawSet, cases, cp=None, scenarios=None, kind="squared"):
    """Run every draw of ``draws`` in every run of ``cases`` (cases and scenario files' names,
    Campaign.runs) for one controller.

    cp: the controller's parameter vector (ClosedLoop.control_names order; default nominal);
    its torque_limit is multiplied by each draw's torque_limit_scale. scenarios: {run:
    Scenario} (default Campaign.scenario_of). Returns {run: {metric: array (len(draws),)}} in
    the order of ``draws``.
    """
    (out,) = pipeline([draw_batches(cache, draws, cases, cp, scenarios, kind)])
    return out
