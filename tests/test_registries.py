"""Every example robot x every registered law x every registered board (issue 24, item 6): the
lists come from examples/ (conftest.EXAMPLE_ROBOTS), twsbgen.laws and twsbgen.boards, so a robot,
a law or a board added there is tested here without an edit. Each robot derives and passes its
structural checks (the mass matrix's); each law on it is zero at rest (where the upright is an equilibrium) and its C, compiled on the host, equals its
Python reference on the harness's vectors; each board family renders its files for it."""

import numpy as np
import pytest

import harness as verify
from conftest import EXAMPLE_ROBOTS, EXAMPLES, require_tool
from twsbgen import boards, laws
from twsbgen.codegen.render import board_files, generate
from twsbgen import controllers
from twsbgen.controllers import build_law
from twsbgen.model import structural_checks
from twsbgen.spec import load_controller


def test_the_example_robots_are_found():
    assert {"paper_sim", "reaction_torque", "nxtway_gs", "experiment"} <= set(EXAMPLE_ROBOTS)
    assert "anpd_gains" not in EXAMPLE_ROBOTS and "board_discovery" not in EXAMPLE_ROBOTS


@pytest.mark.slow
@pytest.mark.parametrize("robot", EXAMPLE_ROBOTS)
def test_every_law_and_every_board_on_every_example_robot(robot, model_of, tmp_path):
    require_tool("gcc")
    model = model_of(robot)
    spec = model.spec
    # every check holds (experiment_mass rests leaning: its trim is found, tests/test_trim.py)
    checks = structural_checks(model)
    failed = [c for c in checks if not c.holds]
    assert not failed, f"{robot}: {failed}"
    for name, record in laws.LAWS.items():
        controller = load_controller(EXAMPLES / ("pid_gains.toml" if name == "pid" else "anpd_gains.toml"),
                                     law=name)
        program = build_law(model, controller)
        # at the trim with zero error the law gives the holding commands (0 upright); the
        # pitch as the law holds it (evaluate's 30 digits leave e ~ 1e-19: NPD's |e|^c, 1e-8)
        trim = controllers.exact(program.trim_pitch)
        at_rest = program.evaluate([0.0] * 4 + [trim, 0.0], [0.0] * 3)
        assert abs(at_rest["torque_left"] - program.hold[0]) < 1e-6, (robot, name)
        assert abs(at_rest["torque_right"] - program.hold[1]) < 1e-6, (robot, name)
        result = generate(spec, controller, program)
        assert record.title in result.controller["twsb_controller.c"]
        host = verify.HostController(verify.write_files(result.controller, tmp_path / name),
                                     result.program.parameter_names)
        reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
        params = dict(reference.DEFAULT_PARAMS)
        vectors = np.vstack([verify.edge_vectors(params), verify.random_vectors(500, 5, params)])
        (ta, sa), (tb, sb) = host.run(vectors), verify.run_reference(reference, vectors)
        assert len(verify.agree(ta, sa, tb, sb)) == 0, (robot, name)
        for board in boards.BOARDS:     # its own files (the controller's are checked above)
            files = board_files(spec, controller, boards.get(board))
            assert files and all(files.values()), (robot, name, board)
