"""Campaign integrity (issue 16, item 6): chunk files stamped and checked on resume, campaigns
beyond the limits refused before anything is written, workers that die with their parent, and
Ctrl-C at any moment giving exit 130 and one line."""

import contextlib
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT, write_campaign as write

from twsbgen import robustness as rb
from twsbgen.robustness.campaign import LIMITS

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"

SMALL = """
samples = 8
seed = 3
chunk_size = 2
[parameters."*"]
relative = 0.1
[noise]
pitch = 0.001
[scenarios]
cases = ["1", "2"]
duration = 0.5
"""


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """An uninterrupted run of SMALL: (campaign file, its output folder)."""
    folder = tmp_path_factory.mktemp("whole")
    campaign = write(folder, SMALL)
    rb.run_campaign(rb.make_plan(ROBOT, [GAINS], campaign), folder / "out", progress=False)
    return campaign, folder / "out"


def partial_copy(whole, tmp_path):
    """A copy of the whole run without its results: what an interrupted run leaves."""
    import shutil
    out = tmp_path / "part"
    shutil.copytree(whole[1], out)
    for name in ("samples.csv", "summary.md"):
        (out / name).unlink()
    shutil.rmtree(out / "plots")
    return out


# --- chunk files ------------------------------------------------------------------------

def damage_truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def damage_flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF            # inside a stored column: the zip's CRC fails
    path.write_bytes(bytes(data))


@pytest.mark.slow
@pytest.mark.parametrize("damage", [damage_truncate, damage_flip, lambda p: p.write_bytes(b"")],
                         ids=["truncated", "bit-flipped", "empty"])
def test_damaged_chunk_is_recomputed_on_resume_with_one_warning(whole, tmp_path, run_cli, damage):
    out = partial_copy(whole, tmp_path)
    damage(out / "chunks" / "chunk-000001.npz")
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")
    assert status == 0, err
    line = one_line(err)
    assert line.startswith("twsbgen: warning: ") and "chunk-000001.npz" in line
    assert "recomputing it" in line
    assert (out / "samples.csv").read_bytes() == (whole[1] / "samples.csv").read_bytes()


@pytest.mark.slow
def test_chunk_of_another_seeds_campaign_is_recomputed(whole, tmp_path, run_cli):
    campaign, reference = whole
    other = tmp_path / "other"
    rb.run_campaign(rb.make_plan(ROBOT, [GAINS], campaign, seed=4), other, progress=False,
                    write_outputs=False)
    out = partial_copy(whole, tmp_path)
    foreign = other / "chunks" / "chunk-000002.npz"
    # same chunk index, same controllers, same sample numbers: only the stamp tells it apart
    with np.load(foreign) as data:
        assert list(np.unique(data["sample"])) == [4, 5]
    (out / "chunks" / "chunk-000002.npz").write_bytes(foreign.read_bytes())
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")
    assert status == 0, err
    assert "another campaign" in one_line(err) and "chunk-000002.npz" in err
    assert (out / "samples.csv").read_bytes() == (reference / "samples.csv").read_bytes()


def test_chunk_files_carry_the_campaign_hash_seed_and_index(whole):
    plan = rb.read_plan(whole[1])
    with np.load(whole[1] / "chunks" / "chunk-000003.npz") as data:
        assert str(data["__campaign__"]) == plan.digest
        assert int(data["__seed__"]) == 3 and int(data["__index__"]) == 3
    cols, problem = rb.load_chunk(whole[1], 3, plan)
    assert problem is None and set(cols["sample"]) == {6, 7}
    # a chunk file renamed to another index is refused by its stamp
    import shutil
    shutil.copy(whole[1] / "chunks" / "chunk-000003.npz", whole[1] / "chunks" / "chunk-000009.npz")
    try:
        cols, problem = rb.load_chunk(whole[1], 9, plan)
        assert cols is None and "chunk 3" in problem
    finally:
        (whole[1] / "chunks" / "chunk-000009.npz").unlink()


@pytest.mark.slow
def test_a_chunk_edited_consistently_is_recomputed_on_resume(whole, tmp_path, run_cli):
    """Issue 28, item 3: a column set to 12345 and the chunk saved again with its stamps and
    rows intact passed every check; the manifest's SHA-256 of the chunk tells it apart."""
    out = partial_copy(whole, tmp_path)
    path = out / "chunks" / "chunk-000001.npz"
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["max_abs_pitch"] = np.full_like(arrays["max_abs_pitch"], 12345.0)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    plan = rb.read_plan(out)
    assert rb.load_chunk(out, 1, plan, hashes={})[1] == "campaign.json keeps no SHA-256 of it"
    assert "SHA-256" in rb.load_chunk(out, 1, plan)[1]
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")
    assert status == 0, err
    line = one_line(err)
    assert "chunk-000001.npz" in line and "SHA-256" in line and "recomputing it" in line
    assert (out / "samples.csv").read_bytes() == (whole[1] / "samples.csv").read_bytes()
    assert rb.load_chunk(out, 1, plan)[1] is None                 # recomputed and recorded


def test_the_manifest_keeps_each_chunks_hash_and_the_versions(whole):
    import hashlib
    import json
    manifest = json.loads((whole[1] / rb.MANIFEST).read_text())
    assert manifest["chunks"] == {
        str(i): hashlib.sha256((whole[1] / "chunks" / f"chunk-{i:06d}.npz").read_bytes()).hexdigest()
        for i in range(4)}
    versions = rb.software()
    assert manifest["versions"] == list(versions)
    assert [v.split()[0] for v in versions[:3]] == ["twsbgen", "casadi", "sympy"]
    assert "gcc" in versions[3].lower()
    plan = rb.read_plan(whole[1])
    assert plan.versions == versions
    # the versions are the campaign's identity, the chunks' hashes are not
    import dataclasses
    assert dataclasses.replace(plan, versions=versions[:2]).digest != plan.digest
    assert rb.manifest_text(plan, {0: "0" * 64}) != rb.manifest_text(plan)


@pytest.mark.slow
def test_a_campaign_is_resumed_only_by_the_versions_it_started_with(whole, tmp_path, run_cli):
    import json
    out = partial_copy(whole, tmp_path)
    manifest = json.loads((out / rb.MANIFEST).read_text())
    manifest["versions"][1] = "casadi 0.0.1"
    (out / rb.MANIFEST).write_text(json.dumps(manifest))
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")
    assert status == 2
    line = one_line(err)
    assert "casadi 0.0.1" in line and "start a new campaign" in line


# --- limits: refused before campaign.json is written --------------------------------------

LIMITED = [
    ("[scenarios]\nduration = 1e7\n", "scenarios.duration", "limit of 1000000"),
    ("[delay]\nmeasurement = 1000000\n", "delay.measurement", "1e+06 control periods"),
    ("[parameters.g]\nrelative = 1e308\n", "parameters.g.relative", "limit of 10"),
    ("[parameters.g]\nabsolute = 1e308\ndistribution = \"normal\"\n", "parameters.g.absolute",
     "this spread reaches inf"),
    ("samples = 1000000000000\n", "samples", "1000000000000 draws is above the limit of 1000000"),
    ("samples = 900000\n[scenarios]\ncases = [\"1\", \"2\", \"noise\"]\n", "samples",
     "2700000 closed loops, above the limit of 2500000"),
    ("chunk_size = 1000000\n", "chunk_size", "above the limit of 100000"),
    ("chunk_size = 100000\nsamples = 100000\n[scenarios]\nduration = 1000.0\n", "chunk_size",
     "GiB"),
    ("[delay]\nmeasurement = [0, 10]\nactuation = [0, 10]\n", "delay", "121 (measurement"),
    ("[noise]\npitch = 1e300\n", "noise.pitch", "above the limit of 1e+12"),
    ("[scenarios]\ninitial_tilt = 1e300\n", "scenarios.initial_tilt", "limit of 1e+12"),
]


@pytest.mark.slow
@pytest.mark.parametrize("text, key, problem", LIMITED, ids=[k + ":" + p for _, k, p in LIMITED])
def test_campaign_beyond_the_limits_exits_2_and_writes_nothing(tmp_path, run_cli, text, key, problem):
    campaign = write(tmp_path, text)
    out = tmp_path / "out"
    from test_robustness import time_limit
    with time_limit(60):       # a guard against a hang, not a speed measurement
        status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                                 "--out", out, "--no-progress")
    assert status == 2, err
    line = one_line(err)
    assert f"{campaign}: {key}: " in line and problem in line, line
    assert not out.exists()
    # the folder is free for the corrected campaign
    write(tmp_path, SMALL.replace("samples = 8", "samples = 2"))
    status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                             "--out", out, "--no-progress")
    assert status == 0, err
    assert (out / "campaign.json").exists() and (out / "samples.csv").exists()


def test_command_line_overrides_beyond_the_limits_name_the_option(tmp_path, run_cli):
    campaign = write(tmp_path, SMALL)
    status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                             "--samples", 10**12, "--out", tmp_path / "out")
    assert status == 2 and one_line(err).startswith("twsbgen: error: --samples: 1000000000000 draws")
    status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                             "--chunk-size", LIMITS["chunk_size"] + 1, "--out", tmp_path / "out")
    assert status == 2 and "--chunk-size: 100001 draws per chunk" in one_line(err)
    assert not (tmp_path / "out").exists()


class FailingExecutor(rb.InlineExecutor):
    def submit(self, fn, /, *args, **kwargs):
        raise RuntimeError("the cluster went away")


def test_a_first_run_that_fails_before_any_chunk_leaves_no_manifest(tmp_path):
    plan = rb.make_plan(ROBOT, [GAINS], write(tmp_path, SMALL))
    out = tmp_path / "deep" / "out"
    with pytest.raises(RuntimeError):
        rb.run_campaign(plan, out, FailingExecutor(), progress=False)
    assert not (tmp_path / "deep").exists()
    rb.run_campaign(plan, out, progress=False, write_outputs=False)   # the folder is reusable
    assert len(list((out / "chunks").iterdir())) == 4


# --- processes: workers die with the parent, Ctrl-C exits 130 -------------------------------

def cli_process(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "twsbgen.cli", *map(str, args)], cwd=cwd,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def children(pid):
    """Pids of the processes whose parent is ``pid``."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


def alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def stop(process):
    """Kill a test's process group for good (finally blocks)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    for pipe in (process.stdout, process.stderr):
        pipe.close()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_of_the_parent_kills_its_worker_processes(tmp_path):
    campaign = write(tmp_path, SMALL.replace("samples = 8", "samples = 40")
                     .replace("duration = 0.5", "duration = 2.0"))
    process = cli_process("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                          "--workers", 2, "--out", tmp_path / "out", "--no-progress")
    workers = []
    try:
        # the two pool workers (the spawn pool's resource tracker is a child too)
        wait_for(lambda: len(children(process.pid)) >= 3, 300, "the worker processes")
        wait_for(lambda: (tmp_path / "out" / "chunks").is_dir(), 300, "a first chunk")
        workers = children(process.pid)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=60)
        wait_for(lambda: not any(alive(p) for p in workers), 60, "the workers to die")
    finally:
        for pid in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        stop(process)


# Not tested: a SIGINT sent to the process while CasADi's "shell" compiler runs (numeric.jit) is
# discarded, because the compiler runs through system(), which ignores SIGINT in the caller.
# With --workers the compiles run in the workers and the parent always hears Ctrl-C.
@pytest.mark.slow
@pytest.mark.parametrize("moment", ["start-up", "running"])
def test_sigint_at_any_moment_exits_130_with_one_line_and_resume_completes(whole, tmp_path, moment):
    campaign, reference = whole
    out = tmp_path / "out"
    process = cli_process("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                          "--out", out, "--no-progress",
                          *(["--workers", 2] if moment == "running" else []))
    try:
        if moment == "start-up":
            time.sleep(0.5)          # importing, reading, deriving
        else:
            wait_for(lambda: len(list((out / "chunks").glob("chunk-*.npz"))) >= 1
                     if (out / "chunks").is_dir() else False, 300, "a saved chunk")
        os.kill(process.pid, signal.SIGINT)
        _, err = process.communicate(timeout=120)
    finally:
        stop(process)
    if process.returncode == 0:
        pytest.skip(f"the campaign finished before the SIGINT ({moment})")
    assert process.returncode == 130, err
    assert one_line(err).startswith("twsbgen: interrupted")
    if (out / "campaign.json").exists():
        assert "--resume" in err
        done = subprocess.run([sys.executable, "-m", "twsbgen.cli", "robustness", "--resume",
                               str(out), "--no-progress"], env=dict(os.environ, PYTHONPATH=str(ROOT)),
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        assert (out / "samples.csv").read_bytes() == (reference / "samples.csv").read_bytes()
    else:
        assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_a_folder_in_place_of_a_chunk_is_named_by_the_chunk_not_a_temporary_file(whole, tmp_path,
                                                                                 run_cli):
    """Issue 28, Tracebacks: a directory where a chunk goes was reported under the .tmp name of
    the file that was to replace it."""
    out = partial_copy(whole, tmp_path)
    chunk = out / "chunks" / "chunk-000001.npz"
    chunk.unlink()
    (chunk / "inside").mkdir(parents=True)
    status, _, err = run_cli("robustness", "--resume", out, "--no-progress")
    assert status == 2, err
    line = err.strip().splitlines()[-1]
    assert "Traceback" not in err and "chunk-000001.npz" in line and ".tmp" not in line, err


def test_an_interrupt_during_a_chunk_write_waits_for_the_whole_file(tmp_path):
    """A Ctrl-C inside np.savez (found by the SIGINT test at a random moment: its zip's close
    then raised a ValueError, a traceback and exit 1) arrives once the chunk is written and
    renamed, as the KeyboardInterrupt the CLI turns into its one line and 130."""
    from twsbgen.robustness.files import atomic_write

    path = tmp_path / "chunks" / "chunk-000000.npz"

    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(b"first half ")
            os.kill(os.getpid(), signal.SIGINT)        # delivered now, in the main thread
            fh.write(b"second half")
    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, write)
    assert path.read_bytes() == b"first half second half"
    assert [p.name for p in path.parent.iterdir()] == [path.name]     # no temporary left
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
