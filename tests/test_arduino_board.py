"""Issue 29's arduino-uno and arduino-nano family: the board file and the ATmega328P's pin map.

Each bad file is refused in one line naming the file and the key; the pin map holds the facts of
Microchip DS40002061 (Pin Configurations, Alternate Port Functions) as the Arduino boards number
the pins; the example file spells out every key at its default; the family is one folder of the
registry and no shared code-generation module names it.
"""

import ast
import re
import subprocess

import pytest

from conftest import EXAMPLES, ROOT
from twsbgen import boards
from twsbgen.boards.arduino import chip
from twsbgen.boards.arduino.description import DEFAULTS, SECTIONS
from twsbgen.errors import SpecError
from twsbgen.spec import load_controller, load_robot

EXAMPLE = EXAMPLES / "board_arduino_uno.toml"
PAPER, PAPER_GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
HOBBY, HOBBY_GAINS = EXAMPLES / "hobby_12v.toml", EXAMPLES / "hobby_12v_gains.toml"
UNO = boards.get("arduino-uno")
NANO = boards.get("arduino-nano")


def edited(tmp_path, old, new, name="bad.toml"):
    """The example with ``old`` replaced by ``new`` (once, and it must be there)."""
    text = EXAMPLE.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def refused(board, path, key, problem):
    with pytest.raises(SpecError) as info:
        board.load(path)
    line = str(info.value)
    assert "\n" not in line and line.startswith(f"{path}: {key}: "), line
    assert re.search(problem, line), line
    return line


def test_both_boards_are_registered_from_one_folder():
    assert UNO.name == "arduino-uno" and NANO.name == "arduino-nano"
    assert type(UNO) is type(NANO) and type(UNO).__module__ == "twsbgen.boards.arduino"
    assert UNO.summary and "\n" not in UNO.summary and NANO.summary != UNO.summary


def test_the_example_spells_out_every_key_at_its_default():
    import tomllib
    data = tomllib.loads(EXAMPLE.read_text())
    for section, keys in SECTIONS.items():
        for key, default in DEFAULTS[section].items():
            if isinstance(default, dict):
                assert data[section][key] == default, f"{section}.{key}"
            else:
                assert data[section][key] == default, f"{section}.{key}"
    assert UNO.load(EXAMPLE) == UNO.default_description().__class__(
        **{**UNO.default_description().__dict__, "path": str(EXAMPLE),
           "digest": UNO.load(EXAMPLE).digest})
    # the optional keys are there as comments
    for key in ("watchdog", "period", "fall_limit", "stby", "command"):
        assert re.search(rf"^# {key} = ", EXAMPLE.read_text(), re.M), key


def test_a_uno_file_loads_on_a_nano_but_not_the_other_way(tmp_path):
    assert NANO.load(EXAMPLE).family == "arduino-nano"
    nano = edited(tmp_path, 'family = "arduino-uno"', 'family = "arduino-nano"')
    assert NANO.load(nano).family == "arduino-nano"
    refused(UNO, nano, "mcu.family", "the arduino-uno loader reads only arduino-uno files")
    f4 = edited(tmp_path, 'family = "arduino-uno"', 'family = "stm32f4"', "f4.toml")
    refused(NANO, f4, "mcu.family", "'stm32f4': a board file for another family")
    # and the stm32f4 loader refuses an Uno file the same way
    with pytest.raises(SpecError, match="mcu.family: 'arduino-uno': a board file for another"):
        boards.get("stm32f4").load(EXAMPLE)


@pytest.mark.parametrize("old, new, key, problem", [
    # a pin used twice, the fixed ones included
    ('in1 = "D9"', 'in1 = "D7"', "motors.right.in1", "pin D7 is already used by motors.left.in1"),
    ('in2 = "D8"', 'in2 = "A4"', "motors.left.in2", "pin A4 is already used by imu.sda"),
    ('b = "D4"', 'b = "D1"', "encoders.left.b", "pin D1 is already used by telemetry \\(TXD\\)"),
    # PWM on a pin without a timer output, or on Timer0's or Timer1's
    ('pwm = "D3"', 'pwm = "D4"', "motors.left.pwm", "D4 has no timer output for PWM"),
    ('pwm = "D3"', 'pwm = "D9"', "motors.left.pwm", "D9 is OC1A, but Timer1 makes the control"),
    ('pwm = "D11"', 'pwm = "D6"', "motors.right.pwm", "D6 is OC0A, but Timer0 runs the Arduino"),
    ('pwm = "D11"', 'pwm = "D5"', "motors.right.pwm", "D5 is OC0B"),
    # not a pin, or the Nano's analog-only ones on a Uno
    ('a = "D2"', 'a = "D14"', "encoders.left.a", "'D14' is not an Arduino Uno pin"),
    ('a = "D2"', 'a = "PB6"', "encoders.left.a", "not an Arduino Uno pin \\(D0-D13, A0-A5\\)"),
    ('a = "A0"', 'a = "A6"', "encoders.right.a", "A6 and A7 are the Nano's, analog-only"),
    # the TWI and the clock are fixed
    ('sda = "A4"', 'sda = "A2"', "imu.sda", "TWI SDA \\(PC4\\) is fixed on A4"),
    ('clock_hz = 16_000_000', 'clock_hz = 8_000_000', "mcu.clock_hz", "run at 16000000 Hz"),
    ('timer = "Timer1"', 'timer = "Timer2"', "control.timer", "'Timer2' is not one of Timer1"),
    # a period Timer1 cannot make exactly, or too long for it
    ('# period = 0.005', 'period = 0.0000001', "control.period", "not a period Timer1 makes"),
    ('# period = 0.005', 'period = 1.0e-7', "control.period", "exactly at 16000000 Hz"),
    ('# period = 0.005', 'period = 5.0', "control.period", "up to 4.19 s"),
    ('# period = 0.005', 'period = 0.00333333', "control.period", "not a period Timer1 makes"),
    # unknown keys, anywhere
    ('[telemetry]', '[telemetry]\nuart = "USART1"', "telemetry.uart", "unknown key"),
    ('[motors.left]', '[motors.left]\nen = "D3"', "motors.left.en", "unknown key \\(known: in1, in2, pwm, sign\\)"),
    ('name = "uno"', 'name = "uno"\nboard = 1', "board", "unknown key"),
    # the bridges' pins
    ('bridge = "l298n"', 'bridge = "tb6612fng"', "motors.stby", "a TB6612FNG needs its STBY pin"),
    ('# stby = "D6"', 'stby = "D6"', "motors.stby", "an L298N has no STBY pin"),
    # PWM frequency, TWI clock, baud rate, watchdog
    ('pwm_hz = 31_372.5', 'pwm_hz = 20_000.0', "motors.pwm_hz", "not a Timer2 PWM frequency"),
    ('i2c_hz = 400_000', 'i2c_hz = 300_000', "imu.i2c_hz", "whole TWBR in 10..255"),
    ('baud = 115_200', 'baud = 230_400', "telemetry.baud", "off at 16000000 Hz"),
    ('# watchdog = 0.064', 'watchdog = 0.05', "control.watchdog", "not a timeout of the AVR watchdog"),
    ('pull = "up"', 'pull = "down"', "encoders.left.pull", "'down' is not one of up, none"),
    ('left = "+y"', 'left = "-y"', "imu.up", "left-handed frame"),
])
def test_bad_files_are_refused_in_one_line(tmp_path, old, new, key, problem):
    refused(UNO, edited(tmp_path, old, new), key, problem)


def test_the_nanos_analog_only_pins_are_refused_for_every_role(tmp_path):
    for old, new, key in [('a = "A0"', 'a = "A7"', "encoders.right.a"),
                          ('in1 = "D7"', 'in1 = "A6"', "motors.left.in1")]:
        refused(NANO, edited(tmp_path, old, new), key, "analog-only \\(ADC[67]: no port")


def test_a_tb6612fng_with_its_stby_loads(tmp_path):
    path = edited(tmp_path, 'bridge = "l298n"', 'bridge = "tb6612fng"')
    path.write_text(path.read_text().replace('# stby = "D6"', 'stby = "D6"'))
    board = UNO.load(path)
    assert board.bridge == "tb6612fng" and board.stby == "D6"


def test_the_led_pin_warns_but_loads(tmp_path):
    board = UNO.load(edited(tmp_path, 'in2 = "D10"', 'in2 = "D13"'))
    assert len(board.warnings) == 1 and "D13 (motors.right.in2)" in board.warnings[0]


def test_the_controller_period_is_checked_against_timer1_and_the_board(tmp_path):
    robot, gains = load_robot(PAPER), load_controller(PAPER_GAINS)      # 10 ms
    assert UNO.check(UNO.load(EXAMPLE), gains, robot) == "torque"
    assert UNO.check(UNO.load(EXAMPLE), load_controller(HOBBY_GAINS), load_robot(HOBBY)) == "voltage"
    board = UNO.load(edited(tmp_path, "# period = 0.005", "period = 0.005"))
    with pytest.raises(SpecError, match="control.period: 0.005 s differs from the controller's"):
        UNO.check(board, gains, robot)
    board = UNO.load(edited(tmp_path, "# watchdog = 0.064", "watchdog = 0.016", "wd.toml"))
    with pytest.raises(SpecError, match="control.watchdog: 0.016 s is too short"):
        UNO.check(board, gains, robot)


def test_the_cli_refuses_a_bad_file_in_one_line(run_cli, tmp_path):
    bad = edited(tmp_path, 'pwm = "D3"', 'pwm = "D10"')
    status, _, err = run_cli("emit-c", PAPER, "--controller", PAPER_GAINS, "--board",
                             "arduino-uno", "--board-file", bad, "--out", tmp_path / "out")
    assert status == 2 and err.strip().count("\n") == 0
    assert f"{bad}: motors.left.pwm: D10 is OC1B" in err
    assert not (tmp_path / "out").exists()


# -- the pin map: DS40002061 table 1-1 / sec. 14.3, and the Arduino numbering -----------------

def test_the_arduino_pins_map_to_the_ports_of_the_data_sheet():
    ports = {name: (p.port, p.bit) for name, p in chip.PINS.items()}
    assert [ports[f"D{n}"] for n in range(8)] == [("D", n) for n in range(8)]
    assert [ports[f"D{n}"] for n in range(8, 14)] == [("B", n) for n in range(6)]
    assert [ports[f"A{n}"] for n in range(6)] == [("C", n) for n in range(6)]
    assert len(chip.PINS) == 20 and set(chip.NANO_ONLY) == {"A6", "A7"}
    assert all(not p.digital and p.pcint is None for p in chip.NANO_ONLY.values())


def test_the_alternate_functions_of_the_data_sheet():
    # PCINT: PB0-7 PCINT0-7, PC0-6 PCINT8-14, PD0-7 PCINT16-23 (table 14-3, 14-6, 14-9)
    base = {"B": 0, "C": 8, "D": 16}
    assert all(p.pcint == base[p.port] + p.bit for p in chip.PINS.values())
    assert chip.PCINT_GROUPS == {"B": 0, "C": 1, "D": 2}
    # OC0A PD6, OC0B PD5, OC1A PB1, OC1B PB2, OC2A PB3, OC2B PD3
    oc = {f"OC{t}{u}": (chip.PINS[pin].port, chip.PINS[pin].bit)
          for pin, (t, u) in chip.PWM_OUTPUTS.items()}
    assert oc == {"OC0A": ("D", 6), "OC0B": ("D", 5), "OC1A": ("B", 1), "OC1B": ("B", 2),
                  "OC2A": ("B", 3), "OC2B": ("D", 3)}
    assert {chip.PINS[p].port + str(chip.PINS[p].bit): i for p, i in chip.INT_PINS.items()} \
        == {"D2": 0, "D3": 1}                       # INT0 PD2, INT1 PD3
    assert (chip.PINS[chip.TWI_SDA].port, chip.PINS[chip.TWI_SDA].bit) == ("C", 4)
    assert (chip.PINS[chip.TWI_SCL].port, chip.PINS[chip.TWI_SCL].bit) == ("C", 5)
    assert (chip.PINS[chip.UART_RX].port, chip.PINS[chip.UART_RX].bit) == ("D", 0)
    assert (chip.PINS[chip.UART_TX].port, chip.PINS[chip.UART_TX].bit) == ("D", 1)
    assert set(chip.REFUSED_PWM) == {0, 1}


def test_the_clock_dividers():
    assert chip.timer1_ctc(0.01) == (8, 2, 19999)          # 160000 cycles / 8
    assert chip.timer1_ctc(0.005) == (8, 2, 9999)
    assert chip.timer1_ctc(0.001) == (1, 1, 15999)
    assert chip.timer1_ctc(4.194304) == (1024, 5, 65535)
    assert chip.timer1_ctc(4.2) is None and chip.timer1_ctc(1 / 3) is None
    assert chip.twi_bit_rate(400_000) == 12 and chip.twi_bit_rate(100_000) == 72
    ubrr, u2x, err = chip.uart_divisor(115_200)
    assert (ubrr, u2x) == (16, 1) and abs(err - 0.0212) < 1e-3   # the Arduino core's choice
    assert chip.uart_divisor(9600)[:2] == (207, 1)
    assert chip.timer2_pwm(31_372.5)[:3] == ("phase_correct", 1, 1)
    assert chip.timer2_pwm(62_500)[:3] == ("fast", 1, 1)
    assert chip.timer2_pwm(20_000) is None


# -- the registry's rule: one folder, no shared module names it -------------------------------

def test_no_shared_code_generation_module_names_the_family():
    """The family is its folder (twsbgen/boards/arduino/, templates/board/arduino/) and its
    registration there: no other module of twsbgen/ or template names it, and git sees no
    change to a shared module against the commit the family started from."""
    hits = []
    for path in (ROOT / "twsbgen").rglob("*.py"):
        if "arduino" in path.relative_to(ROOT / "twsbgen").parts:
            continue
        if re.search(r"arduino|atmega|avr", path.read_text(), re.I) and "simavr" not in path.parts:
            hits.append(str(path.relative_to(ROOT)))
    for path in (ROOT / "templates").rglob("*"):
        if path.is_file() and "arduino" not in path.parts and "simavr" not in path.parts \
                and re.search(r"arduino", path.read_text(), re.I):
            hits.append(str(path.relative_to(ROOT)))
    # docs/architecture.md's registry table mentions its families; the code must not
    assert hits == [], hits
    base = "d99ed8c"        # issue 29 step 1's parent: the simavr family merged
    shared = ["twsbgen/codegen", "templates/c", "twsbgen/boards/base.py",
              "twsbgen/boards/__init__.py", "twsbgen/boards/stm32f4", "templates/board/stm32f4",
              "templates/board/simavr", "twsbgen/boards/simavr", "twsbgen/reports"]
    out = subprocess.run(["git", "diff", "--name-only", base, "--", *shared], cwd=ROOT,
                         capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip(f"git diff against {base}: {out.stderr.strip()}")
    assert out.stdout.strip() == ""


def test_the_loader_imports_no_stm32_table():
    """The description is read without the STM32F407's tables (boards/stm32f4/chip.py)."""
    import sys
    code = ("import sys; from twsbgen.boards.arduino import description as d; d.default(); "
            "print('twsbgen.boards.stm32f4.chip' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
    tree = ast.parse((ROOT / "twsbgen/boards/arduino/description.py").read_text())
    modules = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not any(m and "stm32f4" in m for m in modules)
