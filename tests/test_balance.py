"""Issue 26 item 1, the robot as flashed: with the default board file, every committed gain
file of the paper robot (tuned_pd, tuned_npd, tuned_anpd, anpd_gains) and the experiment
robot's tuned one hold their robot up for 30 s in PIL (the emulated firmware in QEMU) and SIL,
in case 1, in case 2 with the gravity_23deg pulse, with a 5 deg/s gyro bias and with a 50 mg
accelerometer offset, sensor noise in every run: never past the fall limit, no safe state, the
pitch's peak to peak over the last 3 s at most 0.01 rad, PIL equal to SIL to the bit.
benchmarks/balance_matrix.py prints the whole table (docs/board.md, "Estimator"); the
experiment robot's rows here are the pulse, the one its printed gains fail (a 4 Hz limit cycle
from 1.1 of the pulse, a fall under the estimator's error at 1.0: docs/tuning.md)."""

import pytest

from conftest import require_tool
from harness import BALANCE_GAINS, BALANCE_PP, BALANCE_ROWS, balance_row

PAPER = [("paper_sim", gains, row) for gains in BALANCE_GAINS["paper_sim"] for row in BALANCE_ROWS]
EXPERIMENT = [("experiment", "tuned_experiment", "case 2, gravity_23deg")]


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("robot, gains, row", PAPER + EXPERIMENT,
                         ids=[f"{r}-{g}-{w}" for r, g, w in PAPER + EXPERIMENT])
def test_the_committed_gains_balance_as_flashed_for_30_s(robot, gains, row, firmware_work):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    run, figures = balance_row(robot, gains, row, work=firmware_work(robot, gains))
    assert run.max_command_difference == 0.0 and run.max_pitch_difference == 0.0
    assert figures["pil"] == figures["sil"]
    f = figures["pil"]
    assert not f["fallen"] and f["safe"] == 0, f["verdict"]
    assert f["pp"] <= BALANCE_PP, f
    assert run.overruns == 0
