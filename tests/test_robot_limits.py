"""Issue 27, item 8: a robot file's wheel-speed limit (roles.wheel_speed_limit, a parameter in
rad/s or rpm: the motor's speed against the body) and input-rate limit (inputs.X.rate_limit,
the input's unit per s) are the law's last steps (so simulate, tune, SIL and the emitted C all
run them) and constraints of bound's optimal-control problem."""

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
from twsbgen.controllers import build_law
from twsbgen.errors import SpecError
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

RATE = 40.0         # V/s: 0.4 V a 10 ms period (the unlimited robot takes 0.54 V under the pulse)
SPEED = 30.0        # rad/s against the body (the pulse takes the wheels to 23 rad/s)
HOBBY = (EXAMPLES / "hobby_12v.toml").read_text()
GAINS = EXAMPLES / "hobby_12v_gains.toml"


def _limited(rate=RATE, speed=SPEED):
    text = HOBBY
    for side in ("left", "right"):
        old = f'limit = 12, description = "{side}'
        assert old in text
        text = text.replace(old, f'limit = 12, rate_limit = {rate}, description = "{side}')
    text = text.replace("[coordinates]", f'w_max = {{ value = {speed}, unit = "rad/s", '
                        'description = "wheel speed limit" }\n\n[coordinates]', 1)
    return text.replace('body_length = "Hb"', 'body_length = "Hb"\nwheel_speed_limit = "w_max"')


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    path = tmp_path_factory.mktemp("limits") / "hobby_limited.toml"
    path.write_text(_limited())
    return derive(load_robot(path))


def test_the_limits_are_read_with_their_units(tmp_path):
    path = tmp_path / "rpm.toml"
    path.write_text(_limited().replace('w_max = { value = 30.0, unit = "rad/s"',
                                       'w_max = { value = 300, unit = "rpm"'))
    spec = load_robot(path)
    assert spec.input_rate_limits == [RATE, RATE]
    assert spec.wheel_speed_limit == pytest.approx(300 * 2 * np.pi / 60)
    plain = load_robot(EXAMPLES / "hobby_12v.toml")
    assert plain.input_rate_limits == [None, None] and plain.wheel_speed_limit is None


@pytest.mark.parametrize("old, new, key, problem", [
    ("rate_limit = 40.0", "rate_limit = -1", "inputs.Ul.rate_limit", "must be a positive number"),
    ("rate_limit = 40.0", "rate_limit = inf", "inputs.Ul.rate_limit", "is not finite"),
    ('unit = "rad/s", description = "wheel speed limit"', 'unit = "m", description = "x"',
     "roles.wheel_speed_limit", "'w_max' must be a positive angular speed (rad/s, rpm, ...), got 30.0 m"),
])
def test_a_bad_limit_is_refused_naming_its_key(old, new, key, problem, tmp_path):
    path = tmp_path / "bad.toml"
    text = _limited()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(SpecError) as caught:
        load_robot(path)
    assert caught.value.key == key and problem in str(caught.value), str(caught.value)


def test_the_law_cuts_a_command_that_would_speed_the_wheel_past_its_limit(limited):
    law = build_law(limited, load_controller(GAINS))
    assert [s.name for s in law.state_symbols] == ["command_left_last", "command_right_last"]
    base = [0.0, 0.0, 0.0, 0.0, 0.05, 0.0]        # leaning forward: the law drives forward
    free = law.evaluate(base, [0.0] * 3, state=[0.0, 0.0])
    assert 0 < free["torque_left"] <= RATE * 0.01 + 1e-12     # from 0, one period's step
    fast = law.evaluate([0, 0, SPEED + 0.1, SPEED + 0.1, 0.05, 0.0], [0.0] * 3, state=[0.3, 0.3])
    assert fast["torque_left"] <= 0.0 and fast["torque_right"] <= 0.0
    # the limit is on the speed against the body: the same wheel rate with the body turning
    # with it is slow
    along = law.evaluate([0, 0, SPEED + 0.1, SPEED + 0.1, 0.05, 1.0], [0.0] * 3, state=[0.3, 0.3])
    assert along["torque_left"] > 0


@pytest.mark.slow
def test_simulate_keeps_the_rate_limit_and_the_stored_command_does_not_wind_up(limited):
    from twsbgen.simulate import ClosedLoop, Scenario
    controller = load_controller(GAINS)
    res = ClosedLoop(limited, controller).simulate(Scenario(case="2", pulse="gravity_23deg",
                                                            duration=6.0))
    assert not res.metrics["fallen"], res.metrics["verdict"]
    step = RATE * controller.period
    for u in (res.torque_left, res.torque_right):
        assert abs(u[0]) <= step + 1e-12
        assert np.abs(np.diff(u)).max() <= step * (1 + 1e-9)
    # the same robot without the limits moves its command faster than that
    plain = ClosedLoop(derive(load_robot(EXAMPLES / "hobby_12v.toml")), controller).simulate(
        Scenario(case="2", pulse="gravity_23deg", duration=6.0))
    assert np.abs(np.diff(plain.torque_left)).max() > step


def test_the_emitted_c_runs_the_limits_as_its_reference(limited, tmp_path):
    import harness as verify
    from twsbgen.codegen.render import generate
    require_tool("gcc")
    controller = load_controller(GAINS)
    program = build_law(limited, controller)
    result = generate(limited.spec, controller, program)
    c = result.controller["twsb_controller.c"]
    assert "command_left_last" in c and "command_left_speed" in c
    (ta, sa), (tb, sb) = verify.host_against_reference(result, tmp_path, 500, 5)
    assert len(verify.agree(ta, sa, tb, sb)) == 0


BOUND_SCENARIO = dict(case="1", duration=3.0)


@pytest.fixture(scope="module")
def free_bound():
    """The unlimited robot's bound, once for both derivative backends: it is the same optimum
    (to 14 digits; 122 ipopt iterations, 16 s through CasADi's virtual machine)."""
    from twsbgen.bound import optimal_bound
    from twsbgen.simulate import Scenario
    free = optimal_bound(derive(load_robot(EXAMPLES / "hobby_12v.toml")), load_controller(GAINS),
                         Scenario(**BOUND_SCENARIO), max_iter=300)
    assert free.success, free.status
    return free


@pytest.mark.slow
@pytest.mark.parametrize("derivatives", ["compiled", "casadi"])
def test_bound_keeps_the_limits(tmp_path, derivatives, free_bound):
    """The optimal-control bound under a tight speed limit (3 rad/s) and the rate limit: both
    hold at every sample, and the bound is no lower than the unlimited robot's."""
    from twsbgen.bound import optimal_bound
    from twsbgen.simulate import Scenario
    path = tmp_path / "tight.toml"
    path.write_text(_limited(speed=3.0))
    model = derive(load_robot(path))
    controller = load_controller(GAINS)
    b = optimal_bound(model, controller, Scenario(**BOUND_SCENARIO), derivatives=derivatives,
                      max_iter=300)
    assert b.success, b.status
    steps = np.diff(np.hstack([np.zeros((2, 1)), b.U]), axis=1)
    assert np.abs(steps).max() <= RATE * controller.period * (1 + 1e-6)
    assert np.abs(b.X[3:5] - b.X[5]).max() <= 3.0 * (1 + 1e-6)
    assert b.objective >= free_bound.objective * (1 - 1e-6)
