"""Fuzzing robot descriptions (issue 16): whatever a file says, loading and deriving it either
works or ends in one user error line; nothing it says runs (the work a hostile file may
cost before it is refused is bounded in tests/test_budgets.py)."""


import pytest

from conftest import EXAMPLES
from twsbgen.errors import TwsbError

pytestmark = pytest.mark.slow

BASE = (EXAMPLES / "paper_sim.toml").read_text()
SLOTS = ['"4*Mc*h**2/3"', '"mass of each wheel"', '"kg"', '"Ml"', "0.05", '"phi1"']
TOKENS = ["h", "alpha", "alpha_dot", "phi1_dot", "M", "R", "0", "1", "2", "10", "1e308", "-1",
          "+", "-", "*", "/", "**", "(", ")", "sin(", "cos(", "sqrt(", "log(", "abs(", ",", "'",
          '"', "\\n", "__import__('os')", ".system", "lambda", "x", "ℎ", "*/", "#", "\\\\", "[", "]"]


def test_any_description_derives_or_fails_in_one_line(tmp_path_factory):
    # hypothesis is imported here, not at collection time, where it cost 2 s of every run
    pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings, strategies as st

    @settings(max_examples=150, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(slot=st.sampled_from(SLOTS), pieces=st.lists(st.sampled_from(TOKENS), max_size=12))
    def check(slot, pieces):
        derives_or_fails_in_one_line(tmp_path_factory, slot, pieces)
    check()


def derives_or_fails_in_one_line(tmp_path_factory, slot, pieces):
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    folder = tmp_path_factory.mktemp("fuzz")
    text = "".join(pieces)
    quoted = '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"' if slot.startswith('"') else text
    path = folder / "robot.toml"
    path.write_text(BASE.replace(slot, quoted, 1))
    try:
        derive(load_robot(path))
    except TwsbError as exc:
        message = str(exc)
        assert message and "\n" not in message.replace(str(path), ""), message
    assert not list(folder.glob("MARKER*"))
