"""Outputs are all or nothing (issue 16, item 5): a command writes its whole output into a
staging folder beside --out and makes it --out in one rename; a run killed at any moment leaves
the previous output or the new one, never a mix; the user's own files in the folder survive."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import EXAMPLES, ROOT
from twsbgen.errors import TwsbError
from twsbgen.reports.folders import MANIFEST, output_dir


def _write(target, files):
    with output_dir(target) as tmp:
        for name, text in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text)


def test_a_new_output_replaces_the_old_one_whole_and_keeps_the_users_files(tmp_path):
    target = tmp_path / "out"
    _write(target, {"a.txt": "1", "sub/b.txt": "1", "stale.txt": "1"})
    (target / "my_notes.txt").write_text("mine")              # the user's, not the command's
    _write(target, {"a.txt": "2", "sub/b.txt": "2"})
    files = {str(p.relative_to(target)): p.read_text() for p in target.rglob("*") if p.is_file()}
    assert files == {"a.txt": "2", "sub/b.txt": "2", "my_notes.txt": "mine",
                     MANIFEST: "a.txt\nsub/b.txt\n"}
    assert not [p for p in tmp_path.iterdir() if p.name != "out"]   # no staging left


def test_a_failure_leaves_the_old_output_untouched(tmp_path):
    target = tmp_path / "out"
    _write(target, {"a.txt": "1"})
    with pytest.raises(RuntimeError):
        with output_dir(target) as tmp:
            (tmp / "a.txt").write_text("2")
            raise RuntimeError("boom")
    assert (target / "a.txt").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_disk_errors_are_one_user_error(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(TwsbError, match="cannot write the output"):
        with output_dir(target) as tmp:
            raise OSError(28, "No space left on device")
    assert not target.exists()


def test_the_current_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TwsbError, match="must not be the current folder"):
        with output_dir("."):
            pass


def test_a_run_killed_between_its_renames_is_recovered(tmp_path):
    target = tmp_path / "out"
    _write(target, {"a.txt": "1"})
    dead = 2 ** 22 + 12345                                    # no such process
    os.rename(target, tmp_path / f".twsbgen-out.old.{dead}")  # as if killed after the first rename
    (tmp_path / f".twsbgen-out.new.{dead}").mkdir()
    _write(tmp_path / "other", {"x": "1"})                    # another folder's run: no effect
    assert not target.exists()
    _write(target, {"a.txt": "2"})                            # the next run recovers, then writes
    assert (target / "a.txt").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other", "out"]


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.5, 1.5, 3.0])
def test_sigkill_during_emit_leaves_the_old_or_the_new_output(tmp_path, delay):
    """SIGKILL at several moments of `twsbgen emit-c`: the folder holds one complete output."""
    target = tmp_path / "fw"
    first = [sys.executable, "-m", "twsbgen.cli", "emit-c", EXAMPLES / "paper_sim.toml",
             "--controller", EXAMPLES / "anpd_gains.toml", "--board", "stm32f4", "--out", target]
    subprocess.run([str(a) for a in first], check=True, capture_output=True, cwd=ROOT)
    old = {p.name: p.read_bytes() for p in target.iterdir()}
    second = [str(a) for a in first]
    second[second.index(str(EXAMPLES / "anpd_gains.toml"))] = str(EXAMPLES / "tuned_gains.toml")
    proc = subprocess.Popen(second, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    new = {p.name: p.read_bytes() for p in target.iterdir()} if target.exists() else None
    if new is None:       # killed between the two renames: the next run puts the old one back
        subprocess.run([str(a) for a in first], check=True, capture_output=True, cwd=ROOT)
        new = {p.name: p.read_bytes() for p in target.iterdir()}
        assert new == old
    assert set(new) == set(old)
    digests = {d for text in new.values()
               for d in re.findall(r"input \w+_gains\.toml: sha256 ([0-9a-f]+)", text.decode())}
    assert len(digests) == 1, digests      # every file from the same gains file: no mix
