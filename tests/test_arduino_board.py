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
    from dataclasses import replace
    data = tomllib.loads(EXAMPLE.read_text())
    for section in SECTIONS:
        for key, default in DEFAULTS[section].items():
            assert data[section][key] == default, f"{section}.{key}"
    example, default = UNO.load(EXAMPLE), UNO.default_description()
    assert example == replace(default, path=example.path, digest=example.digest)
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
    registration there: no other module of twsbgen/ or template names it (the simavr harness,
    an ATmega328P too, aside), and none of the commits that made it touched a shared module."""
    hits = []
    for path in (ROOT / "twsbgen").rglob("*.py"):
        if "arduino" in path.relative_to(ROOT / "twsbgen").parts:
            continue
        if re.search(r"arduino", path.read_text(), re.I) and "simavr" not in path.parts:
            hits.append(str(path.relative_to(ROOT)))
    for path in (ROOT / "templates").rglob("*"):
        if path.is_file() and "arduino" not in path.parts and "simavr" not in path.parts \
                and re.search(r"arduino", path.read_text(), re.I):
            hits.append(str(path.relative_to(ROOT)))
    # docs/architecture.md's registry table mentions its families; the code must not
    assert hits == [], hits
    # the commits that made the family (every commit touching its folders) touch no shared
    # module: what later commits do to shared modules for their own reasons is not its edit
    shared = ("twsbgen/codegen/", "templates/c/", "twsbgen/boards/base.py",
              "twsbgen/boards/__init__.py", "twsbgen/boards/stm32f4/", "templates/board/stm32f4/",
              "templates/board/simavr/", "twsbgen/boards/simavr/", "twsbgen/reports/")
    shallow = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT,
                             capture_output=True, text=True)
    if shallow.returncode != 0 or shallow.stdout.strip() != "false":
        pytest.skip("the family's commits need the repository's history (not a shallow clone)")
    out = subprocess.run(["git", "log", "--full-diff", "--name-only", "--format=", "--",
                          "twsbgen/boards/arduino", "templates/board/arduino"], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    touched = {line for line in out.stdout.splitlines() if line}
    assert "twsbgen/boards/arduino/__init__.py" in touched
    assert sorted(f for f in touched if f.startswith(shared)) == []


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


# -- the firmware: rendered, built with the bare Makefile, sized, laid out for Arduino -----

AVR_HEADER = "/usr/lib/avr/include/avr/iom328p.h"
TWI_HEADER = "/usr/lib/avr/include/util/twi.h"
COMMON_HEADER = "/usr/lib/avr/include/avr/common.h"     # SREG, SP
ROBOTS = {"paper": (PAPER, PAPER_GAINS), "hobby_12v": (HOBBY, HOBBY_GAINS)}
# c1 = 0.1 and c2 = 1.1: a fast-pow table each (1.25 KB, more than half the SRAM if it were there)
EXPERIMENT = (EXAMPLES / "experiment.toml", EXAMPLES / "experiment_gains.toml")


def require_avr():
    from conftest import require_file, require_tool
    for tool in ("avr-gcc", "avr-size", "avr-objcopy", "make"):
        require_tool(tool)
    require_file(AVR_HEADER, "avr-libc")
    require_file(TWI_HEADER, "avr-libc")


def emitted(tmp_path, robot="paper", board=UNO, board_file=EXAMPLE, drive=True):
    from dataclasses import replace
    from twsbgen.codegen.render import generate_c
    spec_path, gains_path = ROBOTS[robot] if robot in ROBOTS else EXPERIMENT
    description = board.load(board_file) if board_file else board.default_description()
    description = replace(description, drive=drive)
    files = generate_c(load_robot(spec_path), load_controller(gains_path), board,
                       description=description)
    folder = tmp_path / f"{robot}_{board.name}"
    folder.mkdir()
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder, files


def test_the_family_renders_its_own_and_the_shared_templates(tmp_path):
    from twsbgen.boards.arduino import OWN, SHARED
    _, files = emitted(tmp_path)
    assert all(name in files for _, name in OWN + SHARED + UNO.user_files)
    # shared by path, never copied: no template of the family's folder repeats a shared one
    own = {p.name for p in (ROOT / "templates/board/arduino").iterdir()}
    assert not own & {t.split("/")[1] for t, _ in SHARED + UNO.user_files}
    # the portable safety C is the one both families include, as the stm32f4 board prints it
    portable = (ROOT / "templates/board/stm32f4/twsb_safety_logic.c.j2").read_text()
    portable = portable.split("-#}\n", 1)[1]          # its Jinja comment prints nothing
    assert "{{" not in portable and "{%" not in portable
    assert portable in files["twsb_safety.c"]
    assert portable in (ROOT / "generated/stm32f4/twsb_safety.c").read_text()
    assert "twsb_stm32f4.h" not in "".join(files.values())
    board_h = files["twsb_board.h"]
    assert "#define TWSB_TIMER1_TOP 19999u" in board_h and "TWSB_TIMER1_CS 2u" in board_h
    assert "#define TWSB_TWBR 12u" in board_h


def test_a_5_ms_period_is_timer1_at_f_cpu_over_8():
    """The period's registers from the solvers the context prints (the whole firmware at 5 ms
    is built and run in simavr by tests/test_arduino_sim.py)."""
    from twsbgen.boards.arduino.context import watchdog_choice
    assert chip.timer1_ctc(0.005) == (8, 2, 9999)       # 16 MHz / 8 = 2 MHz: 10,000 counts
    assert chip.timer1_ctc(0.010) == (8, 2, 19999)
    assert watchdog_choice(UNO.load(EXAMPLE), 0.005) == (2, 64)   # 64 ms >= 50 ms, 5 periods


@pytest.mark.avr
@pytest.mark.parametrize("robot", list(ROBOTS))
def test_the_bare_build_fits_the_atmega328p(tmp_path, robot):
    """-Wall -Wextra -Werror (the Makefile's flags), -Os; flash below the Uno's bootloader;
    static SRAM (data, const tables included, + bss) leaving 512 bytes for the stack, which
    -fstack-usage puts at about 450 at its deepest (docs/board.md)."""
    require_avr()
    folder, _ = emitted(tmp_path, robot)
    out = subprocess.run(["make", "-C", str(folder)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "-Wall -Wextra -Werror" in out.stdout and "-mmcu=atmega328p" in out.stdout
    assert "-DF_CPU=16000000UL" in out.stdout and "-Os" in out.stdout
    assert (folder / "twsb_firmware.hex").stat().st_size > 0
    size = subprocess.run(["make", "-s", "-C", str(folder), "size"], capture_output=True,
                          text=True)
    assert size.returncode == 0, size.stdout + size.stderr
    text, data, bss = map(int, size.stdout.splitlines()[1].split()[:3])
    assert text + data <= chip.FLASH_BYTES - chip.BOOTLOADER_BYTES["arduino-nano"]  # both fit
    assert data + bss <= chip.SRAM_BYTES - 512
    assert re.search(r"^flash \d+ of 32256 bytes, SRAM \d+ of 2048 bytes", size.stdout, re.M)


@pytest.mark.avr
@pytest.mark.parametrize("board, drive", [(UNO, True), (NANO, False)])
def test_the_fast_pow_tables_stay_in_flash(tmp_path, board, drive):
    """avr-gcc copies const data into SRAM unless it is PROGMEM: experiment_gains' two tables
    (2.5 KB with their entries) overflowed the 2 KB and the link failed. They are read with LPM.
    With them the flash is nearly full: the Uno's 32,256 bytes take the drive commands too; the
    old Nano's 30,720 (its 2 KB bootloader) without them (telemetry.drive = false, about 2 KB),
    as docs/board.md says. `make size` checks against the board's own limit."""
    require_avr()
    folder, files = emitted(tmp_path, "experiment", board, drive=drive)
    assert files["twsb_controller.c"].count("TWSB_TABLE = {") == 4      # 2 tables, 2 entry arrays
    out = subprocess.run(["make", "-s", "-C", str(folder), "size"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    text, data, bss = map(int, re.search(r"^ *(\d+)\s+(\d+)\s+(\d+)", out.stdout, re.M).groups())
    limit = chip.FLASH_BYTES - chip.BOOTLOADER_BYTES[board.name]
    assert data + bss <= chip.SRAM_BYTES - 512 and text + data <= limit
    assert f"of {limit} bytes" in out.stdout
    symbols = subprocess.run(["avr-nm", str(folder / "twsb_firmware.elf")], check=True,
                             capture_output=True, text=True).stdout.split("\n")
    tables = [line.split() for line in symbols if "twsb_pow_" in line]
    assert len(tables) == 4 and all(int(address, 16) < 0x800000 for address, _, _ in tables)


@pytest.mark.avr
def test_the_nano_and_a_tb6612fng_build(tmp_path):
    require_avr()
    path = edited(tmp_path, 'bridge = "l298n"', 'bridge = "tb6612fng"')
    path.write_text(path.read_text().replace('# stby = "D6"', 'stby = "D6"')
                    .replace('pwm_hz = 31_372.5', 'pwm_hz = 7812.5'))
    folder, files = emitted(tmp_path, "hobby_12v", NANO, path)
    assert "PORTD |= (uint8_t)(1u << 6u); /* D6 high */" in files["twsb_drivers.c"]
    assert "(1u << WGM21) | (1u << WGM20)" in files["twsb_drivers.c"]       # fast PWM
    assert "arduino:avr:nano" in files["twsb_robot.ino"]
    out = subprocess.run(["make", "-C", str(folder)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "FLASH_BYTES = 30720" in (folder / "Makefile").read_text()    # the old bootloader


def test_make_arduino_lays_out_a_library_and_a_sketch(tmp_path):
    """The Arduino library format 1.5 (library.properties and src/ in the library's folder) and
    a sketch folder named as its .ino, which includes the library's header; the bare main()
    stays out of the library (the core has its own)."""
    from conftest import require_tool
    require_tool("make")
    folder, _ = emitted(tmp_path)
    out = subprocess.run(["make", "-s", "-C", str(folder), "arduino"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    library = folder / "arduino/libraries/TwsbRobot"
    sketch = folder / "arduino/twsb_robot"
    assert {p.name for p in library.iterdir()} == {"library.properties", "src"}
    src = {p.name for p in (library / "src").iterdir()}
    assert {"TwsbRobot.h", "twsb_controller.c", "twsb_board.c", "twsb_drivers.c",
            "twsb_safety.c", "twsb_fmaf_avr.c", "twsb_user.c"} <= src
    assert "main_arduino.c" not in src and "Makefile" not in src
    assert [p.name for p in sketch.iterdir()] == ["twsb_robot.ino"]
    assert "#include <TwsbRobot.h>" in (sketch / "twsb_robot.ino").read_text()
    props = dict(line.split("=", 1) for line in (library / "library.properties").read_text()
                 .splitlines() if line and not line.startswith("#"))
    for key in ("name", "version", "author", "maintainer", "sentence", "paragraph", "category",
                "url", "architectures"):
        assert key in props, key
    assert props["name"] == "TwsbRobot" and props["architectures"] == "avr"
    assert props["includes"] == "TwsbRobot.h" and props["category"] == "Device Control"
    # every line a key=value or a comment (the IDE refuses a library with any other line)
    assert all("=" in line or line.startswith("#") for line in
               (library / "library.properties").read_text().splitlines() if line)


# -- registers and bits: the data sheet's, as avr-libc's header defines them ----------------

# DS40002061 "Register Summary": data-space addresses (an I/O register's is its I/O address +
# 0x20) and bit positions; the interrupt vectors (table 12-6); the TWI status codes (tables
# 22-2, 22-3). Every register, bit and vector name the firmware uses must be here.
AVR_REGISTERS = {
    "PINB": 0x23, "DDRB": 0x24, "PORTB": 0x25, "PINC": 0x26, "DDRC": 0x27, "PORTC": 0x28,
    "PIND": 0x29, "DDRD": 0x2A, "PORTD": 0x2B, "TIFR1": 0x36, "GPIOR0": 0x3E, "GPIOR1": 0x4A,
    "GPIOR2": 0x4B, "PCIFR": 0x3B, "EIFR": 0x3C,
    "EIMSK": 0x3D, "MCUSR": 0x54, "SREG": 0x5F, "WDTCSR": 0x60, "PCICR": 0x68, "EICRA": 0x69,
    "PCMSK0": 0x6B, "PCMSK1": 0x6C, "PCMSK2": 0x6D, "TIMSK1": 0x6F, "TCCR1A": 0x80,
    "TCCR1B": 0x81, "TCNT1": 0x84, "OCR1A": 0x88, "TCCR2A": 0xB0, "TCCR2B": 0xB1,
    "TCNT2": 0xB2, "OCR2A": 0xB3, "OCR2B": 0xB4, "TWBR": 0xB8, "TWSR": 0xB9, "TWDR": 0xBB,
    "TWCR": 0xBC, "UCSR0A": 0xC0, "UCSR0B": 0xC1, "UCSR0C": 0xC2, "UBRR0": 0xC4, "UDR0": 0xC6,
}
AVR_BITS = {
    "PORF": 0, "EXTRF": 1, "BORF": 2, "WDRF": 3,                         # MCUSR
    "WDP0": 0, "WDP1": 1, "WDP2": 2, "WDE": 3, "WDCE": 4, "WDP3": 5,      # WDTCSR
    "TOV1": 0, "OCF1A": 1, "OCF1B": 2, "ICF1": 5, "OCIE1A": 1,            # TIFR1, TIMSK1
    "WGM12": 3,                                                           # TCCR1B
    "WGM20": 0, "WGM21": 1, "COM2B0": 4, "COM2B1": 5, "COM2A0": 6, "COM2A1": 7,  # TCCR2A
    "TWIE": 0, "TWEN": 2, "TWWC": 3, "TWSTO": 4, "TWSTA": 5, "TWEA": 6, "TWINT": 7,  # TWCR
    "ISC00": 0, "ISC01": 1, "ISC10": 2, "ISC11": 3,                       # EICRA
    "INT0": 0, "INT1": 1, "INTF0": 0, "INTF1": 1,                         # EIMSK, EIFR
    "PCIE0": 0, "PCIE1": 1, "PCIE2": 2, "PCIF0": 0, "PCIF1": 1, "PCIF2": 2,  # PCICR, PCIFR
    "U2X0": 1, "UPE0": 2, "DOR0": 3, "FE0": 4,                            # UCSR0A
    "TXEN0": 3, "RXEN0": 4, "UDRIE0": 5, "RXCIE0": 7,                     # UCSR0B
    "UCSZ00": 1, "UCSZ01": 2,                                             # UCSR0C
}
AVR_VALUES = {"SLEEP_MODE_IDLE": 0}                     # SMCR SM2:0 = 000 (table 10-2)
AVR_VECTORS = {"INT0": 1, "INT1": 2, "PCINT0": 3, "PCINT1": 4, "PCINT2": 5,
               "TIMER1_COMPA": 11, "USART_RX": 18, "USART_UDRE": 19}
TWI_STATUS = {"TW_START": 0x08, "TW_REP_START": 0x10, "TW_MT_SLA_ACK": 0x18,
              "TW_MT_SLA_NACK": 0x20, "TW_MT_DATA_ACK": 0x28, "TW_MT_DATA_NACK": 0x30,
              "TW_MT_ARB_LOST": 0x38, "TW_MR_ARB_LOST": 0x38, "TW_MR_SLA_ACK": 0x40,
              "TW_MR_SLA_NACK": 0x48, "TW_MR_DATA_ACK": 0x50, "TW_MR_DATA_NACK": 0x58,
              "TW_BUS_ERROR": 0x00, "TW_READ": 1}


def _header_defines(path):
    out = {}
    for name, value in re.findall(r"^#\s*define\s+(\w+)\s+(.+?)\s*(?:/\*.*)?$",
                                  open(path).read(), re.M):
        m = re.fullmatch(r"_SFR_IO(?:8|16)\((0x[0-9A-Fa-f]+)\)", value)
        if m:
            out[name] = int(m.group(1), 16) + 0x20
            continue
        m = re.fullmatch(r"_SFR_MEM(?:8|16)\((0x[0-9A-Fa-f]+)\)", value)
        if m:
            out[name] = int(m.group(1), 16)
            continue
        m = re.fullmatch(r"_VECTOR\((\d+)\)", value)
        if m:
            out[name] = int(m.group(1))
            continue
        m = re.fullmatch(r"(0x[0-9A-Fa-f]+|\d+)", value)
        out[name] = int(m.group(1), 0) if m else value
    return out


@pytest.mark.avr
@pytest.mark.parametrize("robot", list(ROBOTS))
def test_registers_and_bits_match_the_data_sheet_and_avr_libc(tmp_path, robot):
    require_avr()
    header = {**_header_defines(COMMON_HEADER), **_header_defines(AVR_HEADER)}
    twi = _header_defines(TWI_HEADER)
    for name, address in AVR_REGISTERS.items():
        assert header[name] == address, name
    for name, bit in AVR_BITS.items():
        assert header[name] == bit, name
    for name, value in AVR_VALUES.items():
        assert eval(str(header[name]), {}) == value, name
    for name, number in AVR_VECTORS.items():
        assert header[f"{name}_vect"] == number, name
    for name, code in TWI_STATUS.items():
        assert twi[name] == code, name
    # ... and the firmware names no register, bit or vector outside those tables
    path = edited(tmp_path, 'bridge = "l298n"', 'bridge = "tb6612fng"', "tb.toml")
    path.write_text(path.read_text().replace('# stby = "D6"', 'stby = "D6"'))
    for board_file in (EXAMPLE, path):
        (tmp_path / board_file.stem).mkdir()
        _, files = emitted(tmp_path / board_file.stem, robot, UNO, board_file)
        code = "\n".join(text for name, text in files.items() if name.endswith((".c", ".h")))
        code = re.sub(r"/\*.*?\*/", "", code, flags=re.S)
        words = set(re.findall(r"\b[A-Z][A-Z0-9_]*\b", code))
        used = {w for w in words if w in header and not w.startswith("_")}
        unknown = used - set(AVR_REGISTERS) - set(AVR_BITS) - set(AVR_VALUES)
        assert unknown == set(), unknown
        vectors = set(re.findall(r"\bISR\((\w+)_vect", code)) - {"BADISR"}
        assert vectors <= set(AVR_VECTORS), vectors - set(AVR_VECTORS)
        tw = {w for w in words if w.startswith("TW_")} - {"TW_STATUS"}
        assert tw <= set(TWI_STATUS), tw - set(TWI_STATUS)


@pytest.mark.avr
def test_the_pil_runners_register_facts_are_avr_libcs(tmp_path):
    """twsb_pil_simavr.c (host C: no avr-libc) names the registers, bits and TWI status codes
    it plays the board with as TWSB_AT_<register>, TWSB_BIT_<bit> and TWSB_<TW_ code>: each is
    avr-libc's value for that name."""
    require_avr()
    header = {**_header_defines(COMMON_HEADER), **_header_defines(AVR_HEADER)}
    twi = _header_defines(TWI_HEADER)
    _, files = emitted(tmp_path, "paper", UNO, EXAMPLE)
    facts = re.findall(r"^#define TWSB_(AT|BIT|TW)_(\w+) (0x[0-9A-F]+|\d+)u(?:\s*/\*.*\*/)?$",
                       files["twsb_pil_simavr.c"], re.M)
    kinds = {kind for kind, _, _ in facts}
    assert kinds == {"AT", "BIT", "TW"} and len(facts) >= 30, facts
    for kind, name, value in facts:
        want = twi[f"TW_{name}"] if kind == "TW" else header[name]
        assert int(value, 0) == want, (kind, name, value, want)


@pytest.mark.avr
def test_the_library_and_the_sketch_compile_as_an_arduino_build_would(tmp_path):
    """Without arduino-builder or the Arduino core (not installed): the library's sources with
    the core's C flags (gnu11, ARDUINO defined), the sketch as C++ (gnu++11) with the
    prototypes the builder adds, linked with a stand-in for the core's main(), which calls
    setup() and loop() as the core's does. This checks that the header reads as C++ and that
    the library has no main() of its own; the core's own interrupts (Timer0) are not there."""
    require_avr()
    from conftest import require_tool
    require_tool("avr-g++")
    require_tool("avr-nm")
    folder, _ = emitted(tmp_path)
    subprocess.run(["make", "-s", "-C", str(folder), "arduino"], check=True)
    src = folder / "arduino/libraries/TwsbRobot/src"
    flags = ["-Os", "-mmcu=atmega328p", "-DF_CPU=16000000UL", "-DARDUINO=10819",
             "-DARDUINO_AVR_UNO", "-DARDUINO_ARCH_AVR", "-Wall", "-Wextra", "-Werror",
             "-ffunction-sections", "-fdata-sections", f"-I{src}"]
    objects = []
    for c in sorted(src.glob("*.c")):
        objects.append(tmp_path / f"{c.stem}.o")
        subprocess.run(["avr-gcc", "-std=gnu11", *flags, "-c", str(c), "-o", str(objects[-1])],
                       check=True)
    sketch = tmp_path / "twsb_robot.ino.cpp"       # what the builder makes of the .ino
    sketch.write_text("#include <TwsbRobot.h>\nvoid setup(void);\nvoid loop(void);\n"
                      + (folder / "arduino/twsb_robot/twsb_robot.ino").read_text())
    core = tmp_path / "core_main.cpp"
    core.write_text("void setup(void);\nvoid loop(void);\n"
                    "int main(void) { setup(); for (;;) { loop(); } }\n")
    for cpp in (sketch, core):
        objects.append(cpp.with_suffix(".o"))
        subprocess.run(["avr-g++", "-std=gnu++11", "-fno-exceptions", *flags, "-c", str(cpp),
                        "-o", str(objects[-1])], check=True)
    elf = tmp_path / "sketch.elf"
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Wl,--gc-sections", *map(str, objects),
                    "-lm", "-o", str(elf)], check=True)
    nm = subprocess.run(["avr-nm", str(elf)], check=True, capture_output=True, text=True).stdout
    assert " T twsb_robot_begin" in nm and " T __vector_11" in nm      # TIMER1_COMPA_vect


# arduino-core-avr's core source: the file Debian's gcc-avr 5.4 stops in without the define
ARDUINO_CORE = "/usr/share/arduino/hardware/arduino/avr/cores/arduino/WString.cpp"


@pytest.mark.avr
@pytest.mark.slow
@pytest.mark.parametrize("robot, board", [("paper", "arduino-uno"), ("hobby_12v", "arduino-uno"),
                                          ("paper", "arduino-nano")])
def test_arduino_builder_builds_the_sketch_with_the_core(tmp_path, robot, board):
    """make sketch: the IDE's builder (Debian's arduino-builder and arduino-core-avr) compiles
    the library and the sketch with the Arduino core, Serial and millis included, for the
    board's FQBN, within its flash and SRAM (without the Makefile's DECIMAL_DIG define the
    core's WString.cpp does not compile with gcc-avr 5.4: docs/board.md)."""
    from conftest import require_file, require_tool
    require_avr()
    require_tool("arduino-builder")
    require_file(ARDUINO_CORE, "arduino-core-avr")
    folder, _ = emitted(tmp_path, robot, boards.get(board))
    out = subprocess.run(["make", "-s", "-C", str(folder), "sketch"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    used = re.search(r"Sketch uses (\d+) bytes \(\d+%\) of program storage space\. Maximum is "
                     r"(\d+) bytes", out.stdout)
    ram = re.search(r"Global variables use (\d+) bytes .* Maximum is (\d+) bytes", out.stdout)
    assert used and ram, out.stdout
    assert int(used.group(1)) <= int(used.group(2)) == FLASH_LIMIT[board]
    assert int(ram.group(1)) + 512 <= int(ram.group(2)) == 2048      # room for the stack
    assert (folder / "arduino/build/twsb_robot.ino.hex").stat().st_size > 0


FLASH_LIMIT = {"arduino-uno": 32256, "arduino-nano": 30720}   # boards.txt's upload.maximum_size
