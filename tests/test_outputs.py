"""Outputs are all or nothing (issue 16, item 5): a command writes its whole output into a
staging folder beside --out and makes it --out in one step (an atomic exchange, issue 28 item 6); a run killed at any moment leaves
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


# -- issue 28, item 6: nothing the command did not write is deleted; the folder always exists --

def _tree(folder):
    """{relative name: file text, '-> target' of a link, '/' of a folder} under ``folder``."""
    out = {}
    for root, folders, files in os.walk(folder):
        for name in folders + files:
            path = Path(root) / name
            rel = str(path.relative_to(folder))
            out[rel] = (f"-> {os.readlink(path)}" if path.is_symlink() else "/" if path.is_dir()
                        else path.read_text())
    return out


def _users_things(target):
    """An output with the user's empty folders, links to folders and files inside it."""
    _write(target, {"a.txt": "1", "plots/p.png": "1"})
    (target / "empty").mkdir()
    (target / "plots" / "mine").mkdir()                   # inside a folder the command writes
    (target / "notes").mkdir()
    (target / "notes" / "n.txt").write_text("mine")
    (target / "to_notes").symlink_to("notes")             # a link to a folder inside it
    (target / "elsewhere").symlink_to(target.parent)      # and to one outside
    (target / "to_a").symlink_to("a.txt")                 # a link to a file the command writes
    return {"empty": "/", "plots/mine": "/", "notes": "/", "notes/n.txt": "mine",
            "to_notes": "-> notes", "elsewhere": f"-> {target.parent}", "to_a": "-> a.txt"}


@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "fallback"])
def test_the_users_empty_folders_and_links_are_kept(tmp_path, monkeypatch, exchange):
    """--out deleted the user's empty folders and links to folders inside it."""
    from twsbgen.reports import folders
    if not exchange:
        monkeypatch.setattr(folders, "exchange", lambda a, b: False)
    target = tmp_path / "out"
    users = _users_things(target)
    _write(target, {"a.txt": "2", "plots/p.png": "2"})
    tree = _tree(target)
    assert {k: v for k, v in tree.items() if k in users} == users
    assert tree["a.txt"] == "2" and tree["plots/p.png"] == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_folder_only_the_last_run_wrote_into_is_not_kept(tmp_path):
    target = tmp_path / "out"
    _write(target, {"a.txt": "1", "old/b.txt": "1"})
    _write(target, {"a.txt": "2"})
    assert _tree(target) == {"a.txt": "2", MANIFEST: "a.txt\n"}


class Killed(BaseException):
    """A SIGKILL at this step: nothing after it runs."""


def _killed_at(monkeypatch, step, names, seen):
    """Make the ``step``-th call of the file operations ``names`` (module, attribute) the
    moment the process is killed: it does not happen, nor does anything after it."""
    dead = []
    for module, name in names:
        real = getattr(module, name)

        def fake(*args, _real=real, _name=name, **kwargs):
            if dead:
                return None                                # the process is gone
            seen.append(_name)
            if len(seen) == step:
                dead.append(True)
                raise Killed
            return _real(*args, **kwargs)
        monkeypatch.setattr(module, name, fake)


def test_the_output_folder_exists_at_every_step_of_the_commit(tmp_path, monkeypatch):
    """Between the commit's two renames out/ did not exist; with the exchange it always does,
    holding the old output or the new one, the user's files in either."""
    import shutil as shutil_module

    from twsbgen.reports import folders
    assert folders._renameat2() is not None, "this system has renameat2 (glibc >= 2.28)"
    steps = [(os, "rename"), (os, "link"), (os, "symlink"), (os, "mkdir"),
             (shutil_module, "rmtree"), (folders, "exchange")]
    step = 1
    while True:
        target = tmp_path / f"out{step}"
        users = _users_things(target)
        seen = []
        with monkeypatch.context() as m:
            _killed_at(m, step, steps, seen)
            try:
                _write(target, {"a.txt": "2", "plots/p.png": "2"})
            except Killed:
                pass
            else:
                break
        assert target.is_dir(), (step, seen)
        tree = _tree(target)
        assert {k: v for k, v in tree.items() if k in users} == users, (step, seen)
        assert (tree["a.txt"], tree["plots/p.png"]) in (("1", "1"), ("2", "2")), (step, seen)
        step += 1
    assert "exchange" in seen and "rename" not in seen, seen
    assert step > 5, seen                                  # the kills did land inside the commit


def test_without_the_exchange_two_renames_and_a_kill_between_them_is_recovered(tmp_path,
                                                                              monkeypatch):
    """The documented fallback (no renameat2, or a file system without RENAME_EXCHANGE)."""
    from twsbgen.reports import folders
    monkeypatch.setattr(folders, "_renameat2", lambda: None)
    assert folders.exchange(tmp_path, tmp_path) is False
    target = tmp_path / "out"
    users = _users_things(target)
    seen = []
    with monkeypatch.context() as m:
        _killed_at(m, 2, [(os, "rename")], seen)           # after target aside, before staging in
        with pytest.raises(Killed):
            _write(target, {"a.txt": "2", "plots/p.png": "2"})
    assert not target.exists()
    _write(target, {"a.txt": "3"})                         # the next run puts the old one back first
    tree = _tree(target)
    assert {k: v for k, v in tree.items() if k in users} == users
    assert tree["a.txt"] == "3" and "plots/p.png" not in tree


def test_an_out_that_is_a_link_to_a_folder_stays_a_link(tmp_path):
    """--out given as a symbolic link to a folder: the link was replaced by the new folder (and
    left behind under a staging name); the output goes into the folder it points to."""
    real = tmp_path / "elsewhere" / "out"
    _write(real, {"a.txt": "1"})
    (real / "mine.txt").write_text("mine")
    link = tmp_path / "out"
    link.symlink_to(real)
    _write(link, {"a.txt": "2"})
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert _tree(real) == {"a.txt": "2", "mine.txt": "mine", MANIFEST: "a.txt\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere", "out"]
    assert sorted(p.name for p in real.parent.iterdir()) == ["out"]
