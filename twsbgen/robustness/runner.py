"""Executing a campaign: plans, chunks, executors, chunk files, the manifest and the backends.

This module owns :class:`Plan` (the inputs' paths and sha256 and the sizes, all a worker needs)
and :func:`make_plan`; :func:`run_chunk` (one chunk for every controller and case, picklable,
with the built model cached per process); the executors (:class:`InlineExecutor`,
:func:`process_executor`) and the choice among them and a Dask cluster
(:func:`backend_executor`, :func:`run_on_backend`, what ``twsbgen robustness`` calls); the chunk
files of OUT/chunks/ and the manifest OUT/campaign.json (:func:`read_plan`); and
:func:`run_campaign`, which runs or resumes a campaign on any ``concurrent.futures.Executor``
and writes its report.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TwsbError
from .campaign import load_campaign
from .draws import DrawSet, LoopCache, simulate_draws
from .report import write_report

__all__ = ["Plan", "make_plan", "run_chunk", "InlineExecutor", "process_executor",
           "backend_executor", "run_on_backend", "save_chunk", "load_chunk", "read_plan",
           "run_campaign", "MANIFEST", "METRIC_COLUMNS"]

METRIC_COLUMNS = ("fallen", "fall_time", "position.mse", "position.rmse", "position.mae",
                  "angle.mse", "angle.rmse", "angle.mae", "max_abs_pitch", "settling_time",
                  "control_effort", "objective")


def _digest(path):
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise TwsbError(f"{path}: cannot read: {exc.strerror}") from None


@dataclass(frozen=True)
class Plan:
    """Everything a worker needs to run a chunk: file paths with their sha256, and the sizes.

    controllers: ((name, path, sha256), ...). Small and picklable; a worker rebuilds the model,
    the campaign and the closed loops from the paths (files must be readable where it runs).
    """
    robot: str
    robot_digest: str
    controllers: tuple
    campaign: str
    campaign_digest: str
    samples: int
    seed: int
    chunk_size: int

    @property
    def n_chunks(self):
        return -(-self.samples // self.chunk_size)

    def chunk_range(self, index):
        start = index * self.chunk_size
        return start, min(start + self.chunk_size, self.samples)

    def manifest(self):
        return {"format": 1, "robot": {"path": self.robot, "sha256": self.robot_digest},
                "controllers": [{"name": n, "path": p, "sha256": d} for n, p, d in self.controllers],
                "campaign": {"path": self.campaign, "sha256": self.campaign_digest},
                "samples": self.samples, "seed": self.seed, "chunk_size": self.chunk_size}

    @classmethod
    def from_manifest(cls, data):
        try:
            return cls(robot=data["robot"]["path"], robot_digest=data["robot"]["sha256"],
                       controllers=tuple((c["name"], c["path"], c["sha256"]) for c in data["controllers"]),
                       campaign=data["campaign"]["path"], campaign_digest=data["campaign"]["sha256"],
                       samples=int(data["samples"]), seed=int(data["seed"]),
                       chunk_size=int(data["chunk_size"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise TwsbError(f"campaign.json is not a campaign manifest ({exc})") from None

    def check_files(self):
        """Raise TwsbError if an input file changed since the plan was made."""
        for what, path, digest in ([("robot", self.robot, self.robot_digest),
                                    ("campaign", self.campaign, self.campaign_digest)]
                                   + [("controller", p, d) for _, p, d in self.controllers]):
            if _digest(path) != digest:
                raise TwsbError(f"{path}: the {what} file changed since the campaign started "
                                "(sha256 differs); start a new campaign in another folder")


def make_plan(robot, controllers, campaign, samples=None, seed=None, chunk_size=None) -> Plan:
    """Validate the inputs (SpecError on a bad file) and make the plan of a campaign."""
    from ..model import derive
    from ..simulate import ClosedLoop
    from ..spec import load_controller, load_robot

    spec = load_robot(robot)
    camp = load_campaign(campaign, spec)
    if not controllers:
        raise TwsbError("give at least one --controller")
    model = derive(spec)
    entries, names = [], set()
    for path in controllers:
        c = load_controller(path)
        loop = ClosedLoop(model, c)  # the law must fit the robot
        if "2" in camp.cases:
            loop.disturbance_slot  # case 2 needs a disturbance acting on the pitch
        name, k = Path(path).stem, 2
        while name in names:
            name, k = f"{Path(path).stem}-{k}", k + 1
        names.add(name)
        entries.append((name, str(Path(path).resolve()), c.digest))
    samples = camp.samples if samples is None else int(samples)
    seed = camp.seed if seed is None else int(seed)
    chunk = camp.chunk_size if chunk_size is None else int(chunk_size)
    if samples < 1 or chunk < 1 or seed < 0:
        raise TwsbError("samples and chunk size must be >= 1 and the seed >= 0")
    return Plan(robot=str(Path(robot).resolve()), robot_digest=spec.digest, controllers=tuple(entries),
                campaign=str(Path(campaign).resolve()), campaign_digest=camp.digest,
                samples=samples, seed=seed, chunk_size=chunk)


class _Engine:
    """A process's built objects for one plan: model, campaign, closed loops (cached)."""

    def __init__(self, plan: Plan, threads: int):
        from ..model import derive
        from ..spec import load_controller, load_robot
        plan.check_files()
        spec = load_robot(plan.robot)
        self.model = derive(spec)
        self.campaign = load_campaign(plan.campaign, spec)
        self.controllers = [load_controller(p) for _, p, _ in plan.controllers]
        self.caches = [LoopCache(self.model, c, threads) for c in self.controllers]
        self.scenarios = {case: self.campaign.make_scenario(case) for case in self.campaign.cases}


_ENGINES = {}


def _engine(plan, threads):
    key = (plan, threads)
    if key not in _ENGINES:
        _ENGINES.clear()  # one campaign at a time per process
        _ENGINES[key] = _Engine(plan, threads)
    return _ENGINES[key]


def run_chunk(plan: Plan, index: int, threads: int = 1) -> dict:
    """Simulate chunk ``index`` of ``plan`` for every controller and case.

    Returns columns (dict of arrays, one row per closed loop, ordered by sample, case,
    controller): chunk, sample, case, controller, the drawn values, the metrics.
    Module-level and picklable, so any executor (process pool, Dask) can run it.
    """
    eng = _engine(plan, threads)
    camp = eng.campaign
    start, stop = plan.chunk_range(index)
    draws = DrawSet(camp, eng.caches[0].loop().numeric.p0, plan.seed, range(start, stop))
    per_controller = [simulate_draws(cache, draws, camp.cases, scenarios=eng.scenarios)
                      for cache in eng.caches]
    n, nc, nk = len(draws), len(camp.cases), len(plan.controllers)
    # row r = ((sample * ncases) + case) * ncontrollers + controller
    sample_pos = np.repeat(np.arange(n), nc * nk)
    case_pos = np.tile(np.repeat(np.arange(nc), nk), n)
    ctrl_pos = np.tile(np.arange(nk), n * nc)
    cols = {"chunk": np.full(n * nc * nk, index), "sample": draws.indices[sample_pos],
            "case": np.array(camp.cases)[case_pos],
            "controller": np.array([c[0] for c in plan.controllers])[ctrl_pos]}
    for v in camp.variables:
        cols[v.name] = draws.values[v.name][sample_pos]
    for metric in METRIC_COLUMNS:
        stacked = np.array([[per_controller[k][case][metric] for k in range(nk)] for case in camp.cases])
        cols[metric] = stacked[case_pos, ctrl_pos, sample_pos]   # (nc, nk, n) -> rows
    return cols


class InlineExecutor(cf.Executor):
    """A concurrent.futures executor that runs each task in the calling thread at submit()."""
    in_process = True   # run_campaign gives in-process executors its CasADi thread count

    def submit(self, fn, /, *args, **kwargs):
        future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # KeyboardInterrupt goes through, so Ctrl-C stops the campaign
            future.set_exception(exc)
        return future


def _ignore_sigint():
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def process_executor(workers: int):
    """A pool of ``workers`` processes (spawned; Ctrl-C is handled by the parent). Each
    worker runs its chunks on one thread."""
    import multiprocessing
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_ignore_sigint)


@contextlib.contextmanager
def backend_executor(backend="local", workers=None, scheduler=None):
    """The executor of a backend, as ``(executor, window)`` for :func:`run_campaign`.

    ``local``: None (run_campaign's in-process InlineExecutor, window 1) or, with ``workers``
    > 1, a :func:`process_executor` of that many processes (window 2 x workers). ``dask``: the
    ``Client.get_executor()`` of the scheduler at ``scheduler`` or of a LocalCluster of
    ``workers`` (default 2) one-thread processes (window 2 x the cluster's threads). What it
    started (pool, client, cluster) is shut down on leaving the block, Ctrl-C included.
    """
    if backend not in ("local", "dask"):
        raise TwsbError(f"unknown backend '{backend}' (local, dask)")
    if scheduler and backend != "dask":
        raise TwsbError("--scheduler needs --backend dask")
    client = cluster = executor = None
    try:
        if backend == "dask":
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError:
                raise TwsbError("--backend dask needs dask.distributed, which is not installed "
                                "(pip install 'twsbgen[dask]')") from None
            import logging
            if scheduler:
                try:
                    client = Client(scheduler, timeout=30)
                except (OSError, TimeoutError) as exc:
                    raise TwsbError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            else:
                import signal
                # The worker processes inherit an ignored SIGINT: Ctrl-C stops this process,
                # which cancels the chunks and closes the cluster.
                previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
                try:
                    cluster = LocalCluster(n_workers=workers or 2, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           silence_logs=logging.ERROR)
                finally:
                    signal.signal(signal.SIGINT, previous)
                client = Client(cluster)
            executor = client.get_executor()
            window = 2 * (sum(client.nthreads().values()) or 1)
        elif workers and workers > 1:
            executor = process_executor(workers)
            window = 2 * workers
        else:
            window = None
        yield executor, window
    finally:
        if executor is not None:
            executor.shutdown(wait=False)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def run_on_backend(plan: Plan, out, *, backend="local", workers=None, threads=2, scheduler=None,
                   resume=False, progress=None):
    """:func:`run_campaign` on the executor of :func:`backend_executor` (what ``twsbgen
    robustness`` runs); ``threads`` is the CasADi thread count of the in-process backend."""
    with backend_executor(backend, workers, scheduler) as (executor, window):
        return run_campaign(plan, out, executor, threads=threads, resume=resume, window=window,
                            progress=progress)


# --- chunk files ------------------------------------------------------------------------------

def _chunk_path(out, index):
    return Path(out) / "chunks" / f"chunk-{index:06d}.npz"


def _atomic_write(path, write):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_chunk(out, index, cols):
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, __order__=np.array(list(cols)), **cols)
    _atomic_write(_chunk_path(out, index), write)


def load_chunk(out, index, plan):
    """The saved columns of chunk ``index``, or None if missing or not of this plan."""
    path = _chunk_path(out, index)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            cols = {k: data[k] for k in data["__order__"]}
    except (OSError, ValueError, KeyError):
        return None
    start, stop = plan.chunk_range(index)
    try:
        ok = (set(cols["controller"]) == {c[0] for c in plan.controllers}
              and np.all(cols["chunk"] == index)
              and np.array_equal(np.unique(cols["sample"]), np.arange(start, stop)))
    except KeyError:
        ok = False
    return cols if ok else None


# --- the campaign ----------------------------------------------------------------------------

MANIFEST = "campaign.json"


def _manifest_text(plan):
    return json.dumps(plan.manifest(), indent=2, sort_keys=True) + "\n"


def read_plan(out) -> Plan:
    """The plan of the campaign in folder ``out`` (for --resume)."""
    path = Path(out) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except OSError:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)") from None
    except json.JSONDecodeError as exc:
        raise TwsbError(f"{path}: not valid JSON ({exc})") from None
    return Plan.from_manifest(data)


def run_campaign(plan: Plan, out, executor=None, *, threads=2, resume=False, window=None,
                 progress=None, write_outputs=True):
    """Run (or complete) the campaign ``plan`` in folder ``out``; returns the table of columns.

    executor: any concurrent.futures.Executor (default InlineExecutor, in-process, with
    ``threads`` CasADi threads per map; an executor whose ``in_process`` attribute is true gets
    them too; worker processes always use 1). At most ``window``
    chunks are in flight (default 1 in-process, else twice the executor's workers). Finished
    chunks are saved to out/chunks/ as they arrive; on Ctrl-C the saved ones stay and
    ``resume=True`` completes the campaign. Writes samples.csv, summary.md and plots/.
    """
    out = Path(out)
    manifest = out / MANIFEST
    if manifest.exists():
        if not resume:
            raise TwsbError(f"{out} already holds a campaign: resume it with --resume {out}, "
                            "or choose another --out")
        if read_plan(out) != plan:
            raise TwsbError(f"{out} holds a different campaign ({MANIFEST} differs)")
    elif resume:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)")
    plan.check_files()
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            _atomic_write(manifest, lambda tmp: Path(tmp).write_text(_manifest_text(plan)))
    except OSError as exc:
        raise TwsbError(f"{out}: cannot write output folder: {exc.strerror or exc}") from None

    done = {i: c for i in range(plan.n_chunks) if (c := load_chunk(out, i, plan)) is not None}
    pending = [i for i in range(plan.n_chunks) if i not in done]
    inline = executor is None or getattr(executor, "in_process", False)
    executor = executor or InlineExecutor()
    if window is None:
        window = 1 if inline else 2 * max(1, getattr(executor, "_max_workers", 1) or 1)
    worker_threads = threads if inline else 1
    from tqdm import tqdm
    bar = tqdm(total=plan.samples, initial=sum(np.ptp(plan.chunk_range(i)) for i in done),
               unit="draw", desc="robustness", file=sys.stderr,
               disable=None if progress is None else not progress)
    in_flight = {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < window:
                index = pending.pop(0)
                in_flight[executor.submit(run_chunk, plan, index, worker_threads)] = index
            finished, _ = cf.wait(list(in_flight), return_when=cf.FIRST_COMPLETED)
            for future in sorted(finished, key=in_flight.get):
                index = in_flight.pop(future)
                cols = future.result()
                save_chunk(out, index, cols)
                done[index] = cols
                bar.update(int(np.ptp(plan.chunk_range(index))))
    except KeyboardInterrupt:
        bar.close()
        print(f"robustness: interrupted; {len(done)} of {plan.n_chunks} chunks are saved in "
              f"{out / 'chunks'}; `twsbgen robustness --resume {out}` completes the campaign",
              file=sys.stderr)
        raise
    finally:
        for future in in_flight:
            future.cancel()
        bar.close()
    table = {k: np.concatenate([done[i][k] for i in range(plan.n_chunks)]) for k in done[0]}
    if write_outputs:
        write_report(out, plan, table)
    return table
