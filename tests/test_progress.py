"""What a user sees while a long command runs (issue 30, item 2): progress bars through one
helper (twsbgen.progress) on bound, analyze --roa and pil as on tune and robustness; the global
--quiet and --verbose; an ipopt that does not converge or is interrupted ends with one line
(exit 1 / 130); report text takes any status string."""

import os
import signal

import pytest

from conftest import EXAMPLES

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "tuned_anpd.toml"
SHORT_BOUND = ("bound", ROBOT, "--controller", GAINS, "--duration", "0.5", "--laws", "anpd")


@pytest.mark.parametrize("status", ["Maximum_Iterations_Exceeded", "NonIpopt_Exception_Thrown",
                                    "a|b $x$ <c> \\d"])
def test_red_text_takes_any_status_string(status):
    from twsbgen.reports.document import Doc
    doc = Doc()
    doc.p("ipopt: " + Doc.bad(status))
    doc.table(["status"], [[Doc.bad(status)]])
    md, page = doc.markdown(), doc.html("t")
    from twsbgen.text import markdown
    shown = "**" + markdown(status.upper()) + "**"      # bold capitals, its markup escaped
    assert md.count(shown) == 1 + ("|" not in status), md   # a table cell escapes its "|"
    assert "<C>" not in md and "$X$" not in md and "color" not in md
    assert "\x00" not in md and "\x00" not in page
    assert page.count('<strong class="bad">') == 2 and "<c>" not in page


def test_a_bound_that_does_not_converge_is_one_line_and_exit_1(run_cli, tmp_path):
    out = tmp_path / "bound"
    status, text, err = run_cli(*SHORT_BOUND, "--max-iter", "1", "--out", out)
    assert status == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "ipopt did not converge (Maximum_Iterations_Exceeded, 1 iterations)" in lines[0]
    assert "not a bound" in (out / "comparison.md").read_text()   # the report says it too
    assert "Maximum_Iterations_Exceeded" in text


def test_an_interrupt_during_ipopt_exits_130_with_one_line(run_cli, tmp_path, monkeypatch):
    """A real SIGINT while ipopt iterates (sent from its iteration callback). CasADi catches a
    Ctrl-C there, fails that start with a warning and goes on to the next: before, bound then
    wrote its files and exited 0."""
    from twsbgen import bound, progress

    class Interrupting:
        def __init__(self, *args, **kwargs):
            self.sent = False

        def update(self, n=1):
            if not self.sent:
                self.sent = True
                os.kill(os.getpid(), signal.SIGINT)

        def set_postfix_str(self, *args, **kwargs):
            pass

        def close(self):
            pass
    monkeypatch.setattr(bound, "bar", Interrupting)
    out = tmp_path / "bound"
    status, text, err = run_cli(*SHORT_BOUND, "--laws", "pd,anpd", "--out", out)
    assert status == 130, err
    assert err.strip().splitlines() == ["twsbgen: interrupted"], err
    assert not out.exists()
    assert progress.verbosity() == progress.NORMAL


def test_verbose_shows_bound_s_iterations_and_quiet_shows_nothing(run_cli, tmp_path):
    status, text, err = run_cli("--verbose", *SHORT_BOUND, "--out", tmp_path / "v")
    assert status == 0, err
    assert "bound from anpd: " in err and " iterations" in err and "objective " in err
    assert "] bound from anpd: Solve_Succeeded" in err          # the phase's note
    status, text, quiet = run_cli(*SHORT_BOUND, "--out", tmp_path / "q", "--quiet")
    assert status == 0 and quiet == "", quiet
    assert text.splitlines()[0].startswith("  bound (case 1): ")     # results still print


def test_the_roa_grid_shows_its_runs(paper_model, capsys):
    """analyze --roa's map (roa_grid, one bar per law) counts its runs."""
    from twsbgen import progress
    from twsbgen.analysis import roa
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller
    loop = ClosedLoop(paper_model, load_controller(GAINS))
    progress.set_verbosity(progress.VERBOSE)
    try:
        roa.roa_grid(loop, 0.5, 2.0, (4, 3), duration=1.0, desc="roa anpd")
    finally:
        progress.set_verbosity(progress.NORMAL)
    err = capsys.readouterr().err
    assert "roa anpd: 100%" in err and "12/12" in err, err


def test_a_bar_is_shown_as_the_options_say(monkeypatch):
    import sys

    from twsbgen import progress
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    try:
        assert progress.shown() and progress.shown(True) and not progress.shown(False)
        progress.set_verbosity(progress.QUIET)
        assert not progress.shown() and progress.shown(True)
        monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
        progress.set_verbosity(progress.NORMAL)
        assert not progress.shown()
        progress.set_verbosity(progress.VERBOSE)
        assert progress.shown() and not progress.shown(False)
    finally:
        progress.set_verbosity(progress.NORMAL)


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_shows_the_emulated_seconds(run_cli, tmp_path):
    from conftest import require_tool
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    status, text, err = run_cli("--verbose", "pil", ROBOT, "--controller", GAINS, "--board-file",
                                EXAMPLES / "board_paper_sim.toml", "--duration", "0.5",
                                "--out", tmp_path)
    assert status == 0, err
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert last.startswith("pil: 100%") and "0.50/0.50 emulated s" in last, last
    assert "warning" not in err                  # (a float total once overshot: TqdmWarning)
