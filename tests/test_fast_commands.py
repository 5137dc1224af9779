"""One small end-to-end run of each CLI command (issue 24, item 6): the fast tier's proof that
every command still runs from its arguments to its files, with the smallest options that make
it do its whole job (a few generations, a short horizon, a few draws). What the outputs say is
tested at full size in the command's own test module; here: exit 0, and the files it promises."""

import json

import pytest

from conftest import EXAMPLES, require_tool
from twsbgen import boards

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"


def ok(result):
    status, out, err = result
    assert status == 0, err
    return out


def test_derive(run_cli, tmp_path):
    ok(run_cli("derive", ROBOT, "--out", tmp_path))
    assert (tmp_path / "model.md").is_file()


def test_simulate(run_cli, tmp_path):
    ok(run_cli("simulate", ROBOT, "--controller", GAINS, "--case", "2", "--duration", "1.0",
               "--out", tmp_path))
    assert (tmp_path / "angle.png").is_file()


def test_tune(run_cli, tmp_path):
    # 2 generations of 4 on case 1 of 1 s: the GA, its evaluator and the gains writer
    scenario = tmp_path / "short.toml"
    scenario.write_text("duration = 1.0\n")
    ok(run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "2", "--population", "4",
               "--scenario", scenario, "--no-progress", "--out", tmp_path / "tune"))
    assert list((tmp_path / "tune").glob("*.toml"))


@pytest.mark.parametrize("board", list(boards.BOARDS))
def test_emit_c(run_cli, tmp_path, board):
    ok(run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", board, "--out", tmp_path))
    assert (tmp_path / "twsb_controller.c").is_file()


def test_emit_py(run_cli, tmp_path):
    ok(run_cli("emit-py", ROBOT, "--controller", GAINS, "--out", tmp_path))
    assert list(tmp_path.glob("*.py"))


def test_analyze(run_cli, tmp_path):
    ok(run_cli("analyze", ROBOT, "--controller", GAINS, "--duration", "1.0", "--out", tmp_path))
    assert (tmp_path / "analysis.md").is_file()
    assert json.loads((tmp_path / "analysis.json").read_text())


def test_bound(run_cli, tmp_path):
    ok(run_cli("bound", ROBOT, "--controller", GAINS, "--case", "1", "--duration", "0.5",
               "--max-iter", "20", "--laws", "anpd", "--out", tmp_path))
    assert json.loads((tmp_path / "bound.json").read_text())


def test_robustness(run_cli, tmp_path):
    campaign = tmp_path / "campaign.toml"
    campaign.write_text('samples = 4\nseed = 1\nchunk_size = 2\n[parameters."*"]\nrelative = 0.1\n'
                        '[scenarios]\ncases = ["1"]\nduration = 1.0\n')
    ok(run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
               "--no-progress", "--out", tmp_path / "out"))
    assert (tmp_path / "out" / "samples.csv").read_text().count("\n") == 4 + 1


@pytest.mark.qemu
def test_pil(run_cli, tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    ok(run_cli("pil", ROBOT, "--controller", GAINS, "--board-file", EXAMPLES / "board_paper_sim.toml",
               "--duration", "0.5", "--out", tmp_path))
    assert (tmp_path / "pil.json").is_file()
