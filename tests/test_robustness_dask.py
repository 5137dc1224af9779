"""Dask for real (issue 16, item 7): a `dask scheduler` and two `dask worker` processes on
127.0.0.1, started by the test, run campaigns through `--backend dask --scheduler`. The workers
run in folders of their own, the inputs travel inside the tasks (by content, not by path), a
worker killed mid-campaign loses nothing, and samples.csv equals the local run byte for byte."""

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT, require_tool

from twsbgen import robustness as rb

pytestmark = [pytest.mark.dask, pytest.mark.slow]


@pytest.fixture(autouse=True, scope="module")
def _distributed():
    # when a test runs, not at collection time: dask.distributed takes a second to import
    pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed")


CAMPAIGN = """
samples = 40
seed = 5
chunk_size = 1
[parameters."*"]
relative = 0.15
[noise]
pitch = 0.002
[torque_limit]
range = [0.7, 1.0]
[scenarios]
cases = ["1", "2"]
duration = 2.0
"""


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(args, cwd):
    cwd.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = open(cwd / "log.txt", "w")
    return subprocess.Popen(args, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop(process):
    """terminate, then kill: nothing the test started outlives it."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=60)


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two one-thread workers (no nanny: a killed worker stays dead), each in
    its own working folder; yields (address, {name: worker process}, the scheduler process)."""
    beside = Path(sys.executable).with_name("dask")    # the venv's, when it is not on PATH
    dask = str(beside) if beside.exists() else require_tool("dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes = []
    try:
        processes.append(start([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                "--no-dashboard"], tmp_path / "scheduler"))
        workers = {}
        for name in ("w1", "w2"):
            folder = tmp_path / name
            workers[name] = start([dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                   "--no-nanny", "--no-dashboard", "--name", name,
                                   "--local-directory", str(folder / "dask"),
                                   "--death-timeout", "120"], folder)
            processes.append(workers[name])
        from dask.distributed import Client
        with Client(address, timeout=120) as client:
            client.wait_for_workers(2, timeout=300)
        yield address, workers, processes[0]
    finally:
        for process in reversed(processes):
            stop(process)


def inputs(folder):
    """Copies of the inputs in ``folder`` (so the test may move them away)."""
    folder.mkdir()
    for name in ("paper_sim.toml", "anpd_gains.toml"):
        shutil.copy(EXAMPLES / name, folder / name)
    (folder / "campaign.toml").write_text(CAMPAIGN)
    return folder / "paper_sim.toml", folder / "anpd_gains.toml", folder / "campaign.toml"


def test_tasks_carry_the_input_files_not_their_paths(tmp_path, cluster):
    """The inputs are moved away after the plan is made: the workers never need them."""
    address, _, _ = cluster
    robot, gains, campaign = inputs(tmp_path / "inputs")
    campaign.write_text(CAMPAIGN.replace("samples = 40", "samples = 6"))
    plan = rb.make_plan(robot, [gains], campaign, chunk_size=2)
    local = rb.run_campaign(plan, tmp_path / "local", progress=False, write_outputs=False)
    (tmp_path / "inputs").rename(tmp_path / "gone")
    assert not robot.exists()
    with rb.backend_executor("dask", scheduler=address) as (executor, window):
        remote = rb.run_campaign(plan, tmp_path / "remote", executor, window=window,
                                 progress=False)
    for key in local:
        assert np.array_equal(local[key], remote[key], equal_nan=local[key].dtype.kind == "f"), key
    # written from the carried bytes too
    assert (tmp_path / "remote" / "summary.md").exists()


def test_killing_a_worker_mid_campaign_loses_nothing(tmp_path, cluster, run_cli):
    address, workers, _ = cluster
    robot, gains, campaign = inputs(tmp_path / "inputs")
    status, _, err = run_cli("robustness", robot, "--controller", gains, "--campaign", campaign,
                             "--out", tmp_path / "local", "--no-progress")
    assert status == 0, err

    out = tmp_path / "remote"
    # relative paths from the inputs' folder: they mean nothing in the workers' folders
    process = subprocess.Popen(
        [sys.executable, "-m", "twsbgen.cli", "robustness", robot.name, "--controller", gains.name,
         "--campaign", campaign.name, "--backend", "dask", "--scheduler", address, "--out", str(out),
         "--no-progress"], cwd=robot.parent, env=dict(os.environ, PYTHONPATH=str(ROOT)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while not (out / "chunks").is_dir() or not any((out / "chunks").glob("chunk-*.npz")):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "no chunk after 600 s"
            time.sleep(0.1)
        saved = len(list((out / "chunks").glob("chunk-*.npz")))
        workers["w1"].kill()                   # SIGKILL: its running and queued chunks are lost
        workers["w1"].wait(timeout=60)
        stdout, err = process.communicate(timeout=900)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate(timeout=60)
    assert process.returncode == 0, err
    assert saved < 40, "the campaign was over before the worker was killed"
    assert len(list((out / "chunks").glob("chunk-*.npz"))) == 40
    assert (out / "samples.csv").read_bytes() == (tmp_path / "local" / "samples.csv").read_bytes()
    assert (out / "summary.md").read_bytes() == (tmp_path / "local" / "summary.md").read_bytes()
    # no worker ever saw an input file in its folder
    for name in ("w1", "w2"):
        assert not list((tmp_path / name).glob("*.toml"))


@pytest.mark.parametrize("lose", ["scheduler", "workers"])
def test_a_lost_scheduler_or_every_worker_lost_is_one_line_and_resume_completes(
        tmp_path, cluster, run_cli, lose):
    """Issue 28 item 5: a scheduler killed at 11 of 24 chunks left the campaign idle for 4.5 min,
    then SIGTERM printed a ClosedClientError traceback. Now: one line with the --resume hint and
    a non-zero exit, LOST_AFTER s after the loss; the saved chunks complete byte-identical."""
    address, workers, scheduler = cluster
    robot, gains, campaign = inputs(tmp_path / "inputs")
    status, _, err = run_cli("robustness", robot, "--controller", gains, "--campaign", campaign,
                             "--out", tmp_path / "local", "--no-progress")
    assert status == 0, err
    out = tmp_path / "remote"
    process = subprocess.Popen(
        [sys.executable, "-m", "twsbgen.cli", "robustness", str(robot), "--controller", str(gains),
         "--campaign", str(campaign), "--backend", "dask", "--scheduler", address, "--out",
         str(out), "--no-progress"],
        env=dict(os.environ, PYTHONPATH=str(ROOT), TWSBGEN_DASK_LOST_AFTER="3"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while not (out / "chunks").is_dir() or not any((out / "chunks").glob("chunk-*.npz")):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "no chunk after 600 s"
            time.sleep(0.1)
        if lose == "scheduler":
            os.killpg(scheduler.pid, signal.SIGKILL)
        else:
            for worker in workers.values():
                os.killpg(worker.pid, signal.SIGKILL)
        # a hang guard, not a timing: the line comes TWSBGEN_DASK_LOST_AFTER (3) s after the loss
        stdout, err = process.communicate(timeout=300)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate(timeout=60)
    assert process.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("twsbgen: error: ") and f"--resume {out}" in lines[0], err
    assert ("lost the Dask scheduler" if lose == "scheduler" else "no workers left") in lines[0]
    assert " for 3 s; " in lines[0], lines      # the setting's wait, named
    saved = len(list((out / "chunks").glob("chunk-*.npz")))
    assert 0 < saved < 40 and f"{saved} of 40 chunks are saved" in lines[0], (saved, lines)
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")   # locally
    assert status == 0, err
    assert (out / "samples.csv").read_bytes() == (tmp_path / "local" / "samples.csv").read_bytes()


def test_the_wait_for_a_lost_cluster_is_a_setting_and_nonsense_is_refused(monkeypatch):
    """TWSBGEN_DASK_LOST_AFTER sets how long a campaign waits for a lost scheduler or worker
    (cluster.LOST_AFTER, 20 s, without it); a value that is not a positive number is one line."""
    from twsbgen.errors import TwsbError
    from twsbgen.robustness import cluster
    monkeypatch.delenv("TWSBGEN_DASK_LOST_AFTER", raising=False)
    assert cluster.lost_after() == cluster.LOST_AFTER == 20.0
    monkeypatch.setenv("TWSBGEN_DASK_LOST_AFTER", "2.5")
    assert cluster.lost_after() == 2.5

    class Gone:
        status = "closed"
    watch = cluster.DaskWatch(Gone(), "tcp://x:1")
    assert watch.patience == 2.5 and watch.problem() and watch.lost() is None    # not yet
    for bad in ("0", "-1", "nan", "inf", "soon", ""):
        monkeypatch.setenv("TWSBGEN_DASK_LOST_AFTER", bad)
        with pytest.raises(TwsbError, match="TWSBGEN_DASK_LOST_AFTER") as info:
            cluster.lost_after()
        assert "\n" not in str(info.value)
