"""Executing a campaign: plans, chunks, executors, resume and the backends.

This module owns :class:`Plan` (the inputs' paths, sha256 and bytes, the scenario files' text
and the sizes: all a worker needs, so a remote worker never reads the user's files) and
:func:`make_plan`, which validates everything a campaign will ask for before anything is
written; :func:`run_chunk` (one chunk for every controller and case, picklable, with the built
model cached per process); the executors (:class:`InlineExecutor`, :func:`process_executor`,
whose workers die with their parent) and the choice among them and a Dask cluster
(:func:`backend_executor`, :func:`run_on_backend`, what :mod:`twsbgen.app.robustness` calls;
what a cluster can lose is :mod:`.cluster`'s);
the manifest OUT/campaign.json read back (:func:`read_plan`; its text and the chunk files of
OUT/chunks/, stamped and hashed so that resume recomputes a damaged, foreign or edited chunk,
are :mod:`.files`'); and :func:`run_campaign`, which runs or resumes a campaign on any
``concurrent.futures.Executor`` and writes its report.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import TwsbError
from .campaign import load_campaign
from .cluster import BackendLost, DaskWatch, silence
from .draws import DrawSet, LoopCache, draw_batches, pipeline
from .files import (MANIFEST, atomic_write, chunk_hashes, chunk_path, load_chunk, manifest_text,
                    record_chunks, save_chunk)
from .report import write_report

__all__ = ["Plan", "make_plan", "run_chunk", "InlineExecutor", "process_executor",
           "backend_executor", "run_on_backend", "read_plan", "software", "check_software",
           "run_campaign", "Interrupted", "METRIC_COLUMNS"]

METRIC_COLUMNS = ("fallen", "fall_time", "position.mse", "position.rmse", "position.mae",
                  "angle.mse", "angle.rmse", "angle.mae", "max_abs_pitch", "settling_time",
                  "transient_end", "limit_cycle.position_m", "limit_cycle.position_period_s",
                  "limit_cycle.pitch_rad", "limit_cycle.pitch_period_s",     # simulate.CYCLE_KEYS
                  "control_effort", "objective")


@dataclass(frozen=True)
class Plan:
    """Everything a worker needs to run a chunk: the inputs' paths, sha256 and bytes, the sizes.

    controllers: ((name, path, sha256), ...). scenarios: ((name, path, sha256, text), ...), the
    scenario files that run (from ``--scenario`` or the campaign's ``[scenarios] files``) with
    their whole text: the manifest keeps it, so --resume runs the same scenarios however the
    files changed or moved since, and it is part of the campaign's hash. contents: {sha256:
    (file name, bytes)} of every other input, so a task carries its files and a worker anywhere
    rebuilds the model, the campaign and the closed loops from them (checking each sha256); the
    paths are only what the manifest records for --resume. versions: the software the draws
    are run with (:func:`software`: twsbgen, CasADi, SymPy, the C compiler), part of the
    campaign's identity: a campaign is resumed, and its chunks run, only by those versions.
    Small (a few kB) and picklable; equal plans are the same campaign.
    """
    robot: str
    robot_digest: str
    controllers: tuple
    campaign: str
    campaign_digest: str
    samples: int
    seed: int
    chunk_size: int
    scenarios: tuple = ()
    versions: tuple = ()
    contents: dict = field(default=None, compare=False, repr=False, hash=False)

    @property
    def n_chunks(self):
        return -(-self.samples // self.chunk_size)

    def chunk_range(self, index):
        start = index * self.chunk_size
        return start, min(start + self.chunk_size, self.samples)

    def manifest(self):
        data = {"format": 2, "versions": list(self.versions), "robot": {"path": self.robot, "sha256": self.robot_digest},
                "controllers": [{"name": n, "path": p, "sha256": d} for n, p, d in self.controllers],
                "campaign": {"path": self.campaign, "sha256": self.campaign_digest},
                "samples": self.samples, "seed": self.seed, "chunk_size": self.chunk_size}
        if self.scenarios:   # only then: a campaign of cases keeps the manifest (and hash) it had
            data["scenarios"] = [{"name": n, "path": p, "sha256": d, "text": t}
                                 for n, p, d, t in self.scenarios]
        return data

    @property
    def digest(self):
        """sha256 of the manifest: the campaign's identity, stamped on every chunk file."""
        return hashlib.sha256(manifest_text(self).encode()).hexdigest()

    @classmethod
    def from_manifest(cls, data):
        try:
            plan = cls(robot=data["robot"]["path"], robot_digest=data["robot"]["sha256"],
                       controllers=tuple((c["name"], c["path"], c["sha256"]) for c in data["controllers"]),
                       campaign=data["campaign"]["path"], campaign_digest=data["campaign"]["sha256"],
                       samples=int(data["samples"]), seed=int(data["seed"]),
                       chunk_size=int(data["chunk_size"]),
                       scenarios=tuple((s["name"], s["path"], s["sha256"], s["text"])
                                       for s in data.get("scenarios", [])),
                       versions=tuple(str(v) for v in data.get("versions", [])))
        except (KeyError, TypeError, ValueError) as exc:
            raise TwsbError(f"campaign.json is not a campaign manifest ({exc})") from None
        for name, _, digest, text in plan.scenarios:
            if not isinstance(text, str) or hashlib.sha256(text.encode()).hexdigest() != digest:
                raise TwsbError(f"campaign.json: the text of scenario '{name}' is damaged "
                                "(sha256 differs)")
        return plan

    def _inputs(self):
        return ([("robot", self.robot, self.robot_digest),
                 ("campaign", self.campaign, self.campaign_digest)]
                + [("controller", p, d) for _, p, d in self.controllers])

    def check_files(self):
        """Raise TwsbError if an input file changed since the plan was made."""
        self.with_contents()

    def with_contents(self):
        """This plan carrying its input files' bytes, read from the paths; TwsbError if a file
        is unreadable or changed since the plan was made (sha256 differs)."""
        contents = {}
        for what, path, digest in self._inputs():
            data = _read(path)
            if hashlib.sha256(data).hexdigest() != digest:
                raise TwsbError(f"{path}: the {what} file changed since the campaign started "
                                "(sha256 differs); start a new campaign in another folder")
            contents[digest] = (Path(path).name, data)
        return replace(self, contents=contents)

    @contextlib.contextmanager
    def files(self):
        """The inputs written from ``contents`` into a private temporary folder, as
        ``(robot path, campaign path, [controller paths])``; the folder is removed on leaving.
        Each file keeps its name (a robot without ``name`` is named after its file)."""
        if not self.contents:
            raise TwsbError("this plan carries no input files (make it with make_plan or read_plan)")
        folder = Path(tempfile.mkdtemp(prefix="twsbgen-inputs-"))
        try:
            paths = []
            for k, (what, _, digest) in enumerate(self._inputs()):
                name, data = self.contents[digest]
                if hashlib.sha256(data).hexdigest() != digest:
                    raise TwsbError(f"the {what} file {name} arrived damaged (sha256 differs)")
                (folder / str(k)).mkdir()
                paths.append(folder / str(k) / name)
                paths[-1].write_bytes(data)
            yield paths[0], paths[1], paths[2:]
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def load(self):
        """(RobotSpec, Campaign, [ControllerSpec]) built from the carried files; the campaign
        runs the plan's scenario files (their text)."""
        from ..scenarios import scenario_from_text
        from ..spec import load_controller, load_robot
        with self.files() as (robot, campaign, controllers):
            spec = load_robot(robot)
            camp = load_campaign(campaign, spec)
            if camp.scenario_files and not self.scenarios:
                raise TwsbError("the campaign names scenario files ([scenarios] files) but the "
                                "plan carries none: make it with make_plan")
            if self.scenarios:
                camp = camp.with_scenarios([(name, scenario_from_text(text, path, spec), path)
                                            for name, path, _, text in self.scenarios])
            return spec, camp, [load_controller(p) for p in controllers]


def software() -> tuple:
    """The versions a campaign's results depend on: twsbgen, CasADi and SymPy (the cache's
    :func:`~twsbgen.cache.versions`) and the C compiler that builds the batch kernel ($CC)."""
    from .. import cache
    return (*cache.versions(), cache.compiler_version(os.environ.get("CC", "gcc")))


def check_software(plan):
    """TwsbError unless this process runs the versions ``plan`` was made with."""
    here = software()
    if tuple(plan.versions) != here:
        was = "; ".join(plan.versions) or "versions it did not record"
        raise TwsbError(f"the campaign was started with {was}, this is {'; '.join(here)}: its "
                        "draws would not be the same runs; start a new campaign in another folder")


def _read(path):
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise TwsbError(f"{path}: cannot read: {exc.strerror}") from None


def make_plan(robot, controllers, campaign, samples=None, seed=None, chunk_size=None,
              scenarios=()) -> Plan:
    """Validate the inputs and everything the campaign will ask for (SpecError or TwsbError on a
    bad file, an override out of range or a campaign beyond campaign.LIMITS) and make its plan,
    carrying the input files' bytes and the scenario files' text.

    scenarios: scenario file paths (``--scenario``); without them, the campaign's ``[scenarios]
    files``. Either way each draw runs the campaign's listed cases, then the files (named by
    their stems); a campaign that names files cannot take more with ``scenarios``."""
    from ..model import derive
    from ..scenarios import read_scenario
    from ..simulate import ClosedLoop
    from ..spec import load_controller, load_robot

    spec = load_robot(robot)
    camp = load_campaign(campaign, spec)
    if scenarios and camp.scenario_files:
        raise TwsbError(f"--scenario: {campaign} names its scenario files ([scenarios] files); "
                        "give them there or with --scenario, not both")
    named = []
    for source in [Path(p) for p in scenarios] or camp.scenario_files:
        text, digest, scenario = read_scenario(source, spec)
        named.append((source.stem, source, digest, text, scenario))
    if named:
        camp = camp.with_scenarios([(n, s, p) for n, p, _, _, s in named])
    if not controllers:
        raise TwsbError("give at least one --controller")
    specs = [load_controller(path) for path in controllers]
    samples = camp.samples if samples is None else int(samples)
    seed = camp.seed if seed is None else int(seed)
    chunk = camp.chunk_size if chunk_size is None else int(chunk_size)
    if samples < 1 or chunk < 1 or seed < 0:
        raise TwsbError("samples and chunk size must be >= 1 and the seed >= 0")
    overrides = {"samples": samples if samples != camp.samples else None,
                 "chunk_size": chunk if chunk != camp.chunk_size else None}
    for c in specs:   # before the derivation: a refusal takes a moment, not a model
        camp.check_budget(c.period, len(specs), **overrides)
    model = derive(spec)
    entries, names = [], set()
    for path, c in zip(controllers, specs):
        loop = ClosedLoop(model, c)  # the law must fit the robot
        for run in camp.runs:   # a push needs the disturbance input it acts on
            if camp.scenario_of(run).case == "2":
                loop.channel(camp.scenario_of(run))
        name, k = Path(path).stem, 2
        while name in names:
            name, k = f"{Path(path).stem}-{k}", k + 1
        names.add(name)
        entries.append((name, str(Path(path).resolve()), c.digest))
    plan = Plan(robot=str(Path(robot).resolve()), robot_digest=spec.digest,
                controllers=tuple(entries), campaign=str(Path(campaign).resolve()),
                campaign_digest=camp.digest, samples=samples, seed=seed, chunk_size=chunk,
                scenarios=tuple((n, str(p.resolve()), d, t) for n, p, d, t, _ in named),
                versions=software())
    return plan.with_contents()   # the bytes just validated (refused if they changed meanwhile)


class _Engine:
    """A process's built objects for one plan: model, campaign, closed loops (cached)."""

    def __init__(self, plan: Plan, threads: int):
        from ..model import derive
        check_software(plan)    # a worker elsewhere may run other versions
        spec, self.campaign, self.controllers = plan.load()   # from the bytes the task carries
        self.model = derive(spec)
        self.caches = [LoopCache(self.model, c, threads) for c in self.controllers]
        self.scenarios = {run: self.campaign.scenario_of(run) for run in self.campaign.runs}


_ENGINES = {}


def _engine(plan, threads):
    key = (plan, threads)
    if key not in _ENGINES:
        _ENGINES.clear()  # one campaign at a time per process
        _ENGINES[key] = _Engine(plan, threads)
    return _ENGINES[key]


def run_chunk(plan: Plan, index: int, threads: int = 1) -> dict:
    """Simulate chunk ``index`` of ``plan`` for every controller and scenario.

    Returns columns (dict of arrays, one row per closed loop, ordered by sample, scenario,
    controller): chunk, sample, case (the case or the scenario file's name), controller, the
    drawn values, the metrics.
    Module-level and picklable, so any executor (process pool, Dask) can run it.
    """
    (cols,) = pipeline([_chunk_batches(plan, _engine(plan, threads), index)])
    return cols


def _chunks_in_process(plan: Plan, indices, threads: int):
    """The columns of the chunks ``indices`` in order, as :func:`run_chunk` gives them, with
    their batches in one :func:`draws.pipeline` (a generator): a chunk's draws and its last
    metrics and columns overlap the batches of the chunks around it instead of leaving the
    kernel idle."""
    eng = _engine(plan, threads)
    return pipeline(_chunk_batches(plan, eng, i) for i in indices)


def _chunk_batches(plan, eng, index):
    """The batches of chunk ``index`` (a pipeline stream); returns the function that gives its
    columns once they have run."""
    camp = eng.campaign
    start, stop = plan.chunk_range(index)
    draws = DrawSet(camp, eng.caches[0].loop().numeric.p0, plan.seed, range(start, stop))
    runs = camp.runs
    per_controller = []
    for cache in eng.caches:
        per_controller.append((yield from draw_batches(cache, draws, runs, scenarios=eng.scenarios)))

    def columns():
        results = [metrics() for metrics in per_controller]
        n, nc, nk = len(draws), len(runs), len(plan.controllers)
        # row r = ((sample * ncases) + case) * ncontrollers + controller
        sample_pos = np.repeat(np.arange(n), nc * nk)
        case_pos = np.tile(np.repeat(np.arange(nc), nk), n)
        ctrl_pos = np.tile(np.arange(nk), n * nc)
        cols = {"chunk": np.full(n * nc * nk, index), "sample": draws.indices[sample_pos],
                "case": np.array(runs)[case_pos],
                "controller": np.array([c[0] for c in plan.controllers])[ctrl_pos]}
        for v in camp.variables:
            cols[v.name] = draws.values[v.name][sample_pos]
        for metric in METRIC_COLUMNS:
            stacked = np.array([[results[k][run][metric] for k in range(nk)] for run in runs])
            cols[metric] = stacked[case_pos, ctrl_pos, sample_pos]   # (nc, nk, n) -> rows
        return cols
    return columns


class InlineExecutor(cf.Executor):
    """A concurrent.futures executor that runs each task in the calling thread at submit()."""
    in_process = True   # run_campaign gives in-process executors its simulation thread count

    def submit(self, fn, /, *args, **kwargs):
        future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # KeyboardInterrupt goes through, so Ctrl-C stops the campaign
            future.set_exception(exc)
        return future


PR_SET_PDEATHSIG = 1   # linux/prctl.h


def _die_with_parent(parent_pid):
    """Worker initializer: Ctrl-C is the parent's to handle, and the worker dies with it.

    On Linux the kernel sends SIGKILL when the parent goes (prctl PR_SET_PDEATHSIG; the pool
    spawns its workers from the parent's main thread, which lives as long as the parent);
    elsewhere a daemon thread checks the parent every second. If the parent is already gone
    (it died before the prctl), exit now.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    else:
        import threading

        def watch():
            while os.getppid() == parent_pid:
                time.sleep(1.0)
            os._exit(1)
        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent_pid:
        os._exit(1)


def process_executor(workers: int):
    """A pool of ``workers`` spawned processes, one thread each, that ignore Ctrl-C (the parent
    handles it) and die with the parent, even when it is killed (:func:`_die_with_parent`)."""
    import multiprocessing
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_die_with_parent, initargs=(os.getpid(),))


def _stop_workers(executor):
    """Shut a process pool down now: pending chunks cancelled, running ones killed (otherwise
    the interpreter's exit would wait for them to finish). Then wait (2 s at most) for the
    pool's manager thread, which the kills end: until it has closed its wake-up pipe, the
    interpreter's exit hook for process pools may write to that pipe while it is being closed
    ("OSError: Bad file descriptor" printed after the interrupt's one line)."""
    manager = getattr(executor, "_executor_manager_thread", None)
    processes = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.kill()
    if manager is not None:
        manager.join(timeout=2.0)


@contextlib.contextmanager
def backend_executor(backend="local", workers=None, scheduler=None):
    """The executor of a backend, as ``(executor, window)`` for :func:`run_campaign`.

    ``local``: None (run_campaign's in-process InlineExecutor, window 1) or, with ``workers``
    > 1, a :func:`process_executor` of that many processes (window 2 x workers). ``dask``: the
    ``Client.get_executor()`` of the scheduler at ``scheduler`` or of a LocalCluster of
    ``workers`` (default 2) one-thread processes (window 2 x the cluster's threads), with a
    :class:`DaskWatch` as its ``watch`` (run_campaign gives up when the cluster is lost) and
    distributed's own log lines silenced while it runs (the campaign says what happened, in one
    line). What it started (pool, client, cluster) is shut down on leaving the block, Ctrl-C
    included, waiting at most a few seconds for a scheduler that is gone.
    """
    if backend not in ("local", "dask"):
        raise TwsbError(f"unknown backend '{backend}' (local, dask)")
    if scheduler and backend != "dask":
        raise TwsbError("--scheduler needs --backend dask")
    client = cluster = executor = None
    logs = {}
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
            executor.watch = DaskWatch(client, scheduler or cluster.scheduler_address)
            logs = silence(("distributed", "tornado", "asyncio"))
        elif workers and workers > 1:
            executor = process_executor(workers)
            window = 2 * workers
        else:
            window = None
        yield executor, window
    finally:
        if isinstance(executor, cf.ProcessPoolExecutor):
            _stop_workers(executor)
        elif executor is not None:
            executor.shutdown(wait=False)
        if client is not None:
            with contextlib.suppress(Exception):   # a scheduler that is gone: do not wait long
                client.close(timeout=5)
        if cluster is not None:
            cluster.close(timeout=5)
        if client is None or client.status == "closed":   # (a lost one logs on, at exit)
            for logger, level in logs.items():
                logger.setLevel(level)


def run_on_backend(plan: Plan, out, *, backend="local", workers=None, threads=2, scheduler=None,
                   resume=False, progress=None):
    """:func:`run_campaign` on the executor of :func:`backend_executor` (what ``twsbgen
    robustness`` runs); ``threads`` is the simulation thread count of the in-process backend."""
    with backend_executor(backend, workers, scheduler) as (executor, window):
        return run_campaign(plan, out, executor, threads=threads, resume=resume, window=window,
                            progress=progress)


# --- the campaign ----------------------------------------------------------------------------

class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a campaign; str() is the one line that says what is saved and how to go on."""


def read_plan(out) -> Plan:
    """The plan of the campaign in folder ``out`` (for --resume), carrying the input files'
    bytes; TwsbError if a file is gone or changed since the campaign started."""
    path = Path(out) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except OSError:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)") from None
    except json.JSONDecodeError as exc:
        raise TwsbError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise TwsbError(f"{path}: not a campaign manifest")
    return Plan.from_manifest(data).with_contents()


def run_campaign(plan: Plan, out, executor=None, *, threads=2, resume=False, window=None,
                 progress=None, write_outputs=True):
    """Run (or complete) the campaign ``plan`` in folder ``out``; returns the table of columns.

    executor: any concurrent.futures.Executor (default InlineExecutor, in-process, with
    ``threads`` simulation threads per batch; an executor whose ``in_process`` attribute is true gets
    them too; worker processes always use 1). At most ``window`` chunks are in flight (default 1
    in-process, else twice the executor's workers). Finished chunks are saved to out/chunks/ as
    they arrive; a saved chunk that is unreadable or not of this campaign is recomputed, with a
    one-line warning on stderr. On Ctrl-C the saved chunks stay and :class:`Interrupted` says
    so; ``resume=True`` completes the campaign. If the run fails before any chunk is saved, the
    manifest it wrote is removed again, so the folder can be reused. Writes samples.csv,
    summary.md and plots/.
    """
    out = Path(out)
    manifest = out / MANIFEST
    if not plan.versions:   # a plan made by hand: these versions run it
        plan = replace(plan, versions=software())
    if manifest.exists():
        if not resume:
            raise TwsbError(f"{out} already holds a campaign: resume it with --resume {out}, "
                            "or choose another --out")
        if read_plan(out) != plan:
            raise TwsbError(f"{out} holds a different campaign ({MANIFEST} differs)")
    elif resume:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)")
    check_software(plan)
    if not plan.contents:   # a plan made by hand: read (and check) its files here
        plan = plan.with_contents()
    created = [p for p in [out, *out.parents] if not p.exists()]
    wrote_manifest = not manifest.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        if wrote_manifest:
            atomic_write(manifest, lambda tmp: Path(tmp).write_text(manifest_text(plan)))
    except OSError as exc:
        raise TwsbError(f"{out}: cannot write output folder: {exc.strerror or exc}") from None

    done, recorded = {}, chunk_hashes(out)
    hashes = {}
    for i in range(plan.n_chunks):
        cols, problem = load_chunk(out, i, plan, recorded)
        if cols is not None:
            done[i], hashes[i] = cols, recorded[i]
        elif problem:
            print(f"twsbgen: warning: {chunk_path(out, i)}: {problem}; recomputing it",
                  file=sys.stderr)
    saved_before = len(done)
    try:
        _run_chunks(plan, out, executor, done, hashes, threads, window, progress)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted; {len(done)} of {plan.n_chunks} chunks are saved in "
                          f"{out / 'chunks'}; `twsbgen robustness --resume {out}` completes the "
                          "campaign") from None
    except BackendLost as exc:
        raise BackendLost(f"{exc}; {len(done)} of {plan.n_chunks} chunks are "
                          f"saved in {out / 'chunks'}; `twsbgen robustness --resume {out}` "
                          "completes the campaign") from None
    except BaseException:
        if wrote_manifest and len(done) == saved_before == 0:
            _forget(out, manifest, created)
        raise
    table = {k: np.concatenate([done[i][k] for i in range(plan.n_chunks)]) for k in done[0]}
    if write_outputs:
        try:
            write_report(out, plan, table)
        except KeyboardInterrupt:
            raise Interrupted(f"interrupted while writing the report; all {plan.n_chunks} chunks "
                              f"are saved in {out / 'chunks'}; `twsbgen robustness --resume {out}` "
                              "writes it") from None
    return table


def _forget(out, manifest, created):
    """Remove what a failed first run wrote (the manifest, empty folders it made)."""
    with contextlib.suppress(OSError):
        manifest.unlink()
    for folder in [out / "chunks", *created]:
        with contextlib.suppress(OSError):
            folder.rmdir()   # only if empty


MAX_RETRIES = 3   # times a chunk lost with its worker is submitted again


def _run_chunks(plan, out, executor, done, hashes, threads, window, progress):
    """Run the chunks missing from ``done`` on ``executor``, saving each as it arrives and
    recording its SHA-256 (``hashes``) in the manifest."""
    def store(index, cols):
        hashes[index] = save_chunk(out, index, cols, plan)
        record_chunks(out, plan, hashes)
        done[index] = cols

    pending = [i for i in range(plan.n_chunks) if i not in done]
    inline = executor is None or getattr(executor, "in_process", False)
    if window is None:
        window = 1 if inline else 2 * max(1, getattr(executor, "_max_workers", 1) or 1)
    worker_threads = threads if inline else 1
    from ..progress import bar as progress_bar
    bar = progress_bar("robustness", plan.samples, "draw", wanted=progress,
                       initial=sum(np.ptp(plan.chunk_range(i)) for i in done))
    in_flight = {}
    retries = {}
    watch = getattr(executor, "watch", None)
    if executor is None:    # the default in-process run: the chunks' batches back to back
        with contextlib.closing(_chunks_in_process(plan, pending, threads)) as chunks:
            try:
                for index, cols in zip(pending, chunks):
                    store(index, cols)
                    bar.update(int(np.ptp(plan.chunk_range(index))))
            finally:
                bar.close()
        return
    try:
        while pending or in_flight:
            # no submission to a cluster short of its scheduler (a closed client raises)
            while pending and len(in_flight) < window and not (watch and watch.problem()):
                index = pending.pop(0)
                in_flight[executor.submit(run_chunk, plan, index, worker_threads)] = index
            finished = _next_finished(in_flight, watch)
            for future in sorted(finished, key=in_flight.get):
                index = in_flight.pop(future)
                try:
                    cols = future.result()
                except (TwsbError, KeyboardInterrupt):
                    raise
                except Exception as exc:  # noqa: BLE001: a lost worker; the chunk is rerun
                    # A remote worker that died takes its task with it (dask reports it in
                    # several ways); the chunk's draws are seeded, so a rerun is the same chunk.
                    if watch is not None and watch.problem():   # the cluster's loss, not the chunk's
                        pending.insert(0, index)
                        continue
                    retries[index] = retries.get(index, 0) + 1
                    if inline or retries[index] > MAX_RETRIES:
                        raise
                    print(f"twsbgen: warning: chunk {index} was lost ({type(exc).__name__}); "
                          "running it again", file=sys.stderr)
                    pending.insert(0, index)
                    continue
                store(index, cols)
                bar.update(int(np.ptp(plan.chunk_range(index))))
    finally:
        for future in in_flight:
            future.cancel()
        bar.close()


def _next_finished(in_flight, watch):
    """The futures of ``in_flight`` that are done, waiting for at least one; with a ``watch``
    (DaskWatch), looking at the cluster every second: BackendLost once it is lost (a lost
    scheduler's futures never finish)."""
    while True:
        if in_flight:
            finished, _ = cf.wait(list(in_flight), timeout=None if watch is None else 1.0,
                                  return_when=cf.FIRST_COMPLETED)
            if finished:
                return finished
        else:                       # nothing submitted: the cluster is short of something
            time.sleep(1.0)
        problem = watch.lost()
        if problem:
            raise BackendLost(problem)
        if not in_flight and watch.problem() is None:
            return set()            # it is back: submit again
