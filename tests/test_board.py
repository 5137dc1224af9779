"""The board description (validation, clock solving) and the stm32f4 board layer it generates:
estimator C against its Python reference, the C trajectory against the simulation's, the drivers
against a register-level fake, and the whole firmware booted in QEMU against the host build."""

import ctypes
import re
import subprocess

import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error, require_tool
from harness import load_reference, run_command, write_files
from harness import Measurement as _Measurement, Sensors as _Sensors
from twsbgen import boards
from twsbgen.boards.stm32f4.chip import solve_clock
from twsbgen.codegen.render import generate_c
from twsbgen.spec import load_controller, load_robot
from twsbgen.trajectory import jerk_limited_reference

ROBOT, GAINS = EXAMPLES / "experiment.toml", EXAMPLES / "experiment_gains.toml"
BOARD = EXAMPLES / "board_discovery.toml"
F4 = boards.get("stm32f4")


def firmware(tmp_path, board_text=None, name="fw"):
    spec, controller = load_robot(ROBOT), load_controller(GAINS)
    board = None
    if board_text is not None:
        path = tmp_path / f"{name}.toml"
        path.write_text(board_text)
        board = F4.load(path)
    files = generate_c(spec, controller, F4, description=board)
    return write_files(files, tmp_path / name), files


# -- the board description -------------------------------------------------------------

def test_example_is_the_defaults():
    a, b = F4.load(BOARD), F4.default_description()
    assert a.clock == b.clock and a.imu == b.imu and a.encoders == b.encoders
    assert a.motors == b.motors and a.trajectory == b.trajectory
    assert a.calibration == b.calibration and a.start_on == b.start_on == "command"
    assert a.safety == b.safety


@pytest.mark.parametrize("hse, sysclk", [(8e6, 100e6), (8e6, 168e6), (25e6, 100e6),
                                         (12e6, 84e6), (16e6, 168e6)])
def test_pll_makes_the_clock_within_rm0090_limits(hse, sysclk):
    c = solve_clock(int(hse), int(sysclk), "x")
    assert c.hse_hz / c.pllm * c.plln / c.pllp == sysclk
    assert 1e6 <= c.hse_hz / c.pllm <= 2e6 and 100e6 <= c.hse_hz / c.pllm * c.plln <= 432e6
    assert c.pclk1_hz <= 42e6 and c.pclk2_hz <= 84e6
    assert c.flash_wait_states == {100e6: 3, 168e6: 5, 84e6: 2}[sysclk]


@pytest.mark.parametrize("edit, key, problem", [
    ('[mcu]\nhse_hz = 8_000_000\nsysclk_hz = 100_000_001\n', "mcu.sysclk_hz", "the PLL cannot make"),
    ('[mcu]\nsysclk_hz = 180_000_000\n', "mcu.sysclk_hz", "24-168 MHz"),
    ('[encoders.left]\ntimer = "TIM6"\n', "encoders.left.timer", "has no encoder mode"),
    ('[encoders.right]\ntimer = "TIM9"\n', "encoders.right.timer", "has no encoder mode"),
    ('[telemetry]\ntx = "PB6"\nuart = "USART1"\nrx = "PA10"\n', "telemetry.tx", "pin PB6 is already used by imu.scl"),
    ('[motors.right]\ndirection = ["PE7", "PE13"]\n', "motors.right.direction", "pin PE7 is already used"),
    ('[encoders.left]\na = "PA0"\n', "encoders.left.a", "cannot carry TIM3_CH1"),
    ('[encoders.right]\ntimer = "TIM3"\n', "encoders.right.timer", "already used"),
    ('[imu]\nup = "-z"\n', "imu.up", "left-handed"),
    ('[imu]\ngyro_range_dps = 300\n', "imu.gyro_range_dps", "not one of"),
    ('[motors]\npwm_hz = 30_001\n', "motors.pwm_hz", "does not divide"),
    ('[motors]\nspeed = 3\n', "motors.speed", "unknown key"),
    ('[control]\nperiod = 0.002\n', "control.period", "differs from the controller's period"),
    ('[motors]\ncommand = "torque"\n', "motors.command", "does not match the robot's input unit"),
    ('[encoders.left]\npull = "weak"\n', "encoders.left.pull", "not one of none, up, down"),
    ('[calibration]\ntime = 2.0\ntimeout = 1.0\n', "calibration.timeout", "must be longer"),
    ('[calibration]\ntime = 0.005\n', "calibration.time", "fewer than 10 periods"),
    ('[calibration]\ngyro_motion = 0\n', "calibration.gyro_motion", "must be positive"),
    ('[calibration]\nstill = 1\n', "calibration.still", "unknown key"),
    ('[control]\narm_band = 0.6\n', "control.arm_band", "not upright"),
    ('[trajectory]\nstart_on = "button"\n', "trajectory.start_on", "not one of command, time"),
    ('[motors]\nbreak_input = "PE14"\n', "motors.break_input", "cannot carry TIM1_BKIN (pins: PA6, PB12, PE15)"),
    ('[motors]\ntimer = "TIM4"\nbreak_input = "PE15"\n[motors.left]\npwm = "PB6"\n[motors.right]\npwm = "PB7"\n',
     "motors.break_input", "TIM4 has no break input (only the advanced timers TIM1 and TIM8"),
    ('[motors]\nbreak_active = "low"\n', "motors.break_active", "needs motors.break_input"),
    ('[motors]\nbreak_input = "PE15"\nbreak_active = "open"\n', "motors.break_active", "not one of low, high"),
    ('[motors]\nbreak_input = "PE15"\n[motors.left]\ndirection = ["PE7", "PE15"]\n', "motors.break_input",
     "pin PE15 is already used by motors.left.direction"),
])
def test_bad_board_exits_2_with_one_line(run_cli, tmp_path, edit, key, problem):
    path = tmp_path / "board.toml"
    path.write_text(edit)
    out = tmp_path / "out"
    status, _, err = run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", "stm32f4",
                             "--board-file", path, "--out", out)
    assert_user_error(status, err, path, key, problem, out)


def test_both_paper_clocks_generate_their_registers(tmp_path):
    for sysclk, pllcfgr, acr in ((100_000_000, 0x05401904, 0x703), (168_000_000, 0x07402A04, 0x705)):
        _, files = firmware(tmp_path, f"[mcu]\nsysclk_hz = {sysclk}\n", name=f"f{sysclk}")
        header = files["twsb_board.h"]
        c = solve_clock(8_000_000, sysclk, "x")
        assert pllcfgr == c.pllm | c.plln << 6 | (c.pllp // 2 - 1) << 16 | 1 << 22 | c.pllq << 24
        assert f"#define TWSB_RCC_PLLCFGR_VALUE 0x{pllcfgr:08X}u" in header
        assert f"#define TWSB_FLASH_ACR_VALUE 0x{acr:08X}u" in header


def test_user_file_is_never_overwritten(run_cli, tmp_path):
    out = tmp_path / "fw"
    args = ("emit-c", ROBOT, "--controller", GAINS, "--board", "stm32f4", "--out", out)
    assert run_cli(*args)[0] == 0
    (out / "twsb_user.c").write_text("/* mine */\n")
    (out / "twsb_app.c").write_text("stale\n")
    assert run_cli(*args)[0] == 0
    assert (out / "twsb_user.c").read_text() == "/* mine */\n"
    assert (out / "twsb_app.c").read_text() != "stale\n"
    assert run_cli(*args)[0] == 0                  # and on every later emit
    assert (out / "twsb_user.c").read_text() == "/* mine */\n"


# -- estimator and trajectory: C against Python ----------------------------------------

def _shared(folder, sources, name, flags=()):
    lib = folder / name
    subprocess.run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror",
                    "-Wdouble-promotion", "-ffp-contract=off", "-I", str(folder), *flags,
                    *[str(folder / s) for s in sources], "-lm", "-o", str(lib)], check=True)
    return ctypes.CDLL(str(lib))


@pytest.mark.parametrize("kind", ["complementary", "kalman", "observer"])
def test_estimator_c_equals_its_python_reference(tmp_path, kind):
    require_tool("gcc")
    folder, files = firmware(tmp_path, f'[estimator]\nkind = "{kind}"\n')
    lib = _shared(folder, ["twsb_estimator.c"], "libest.so")
    ref = load_reference(files["twsb_estimator_ref.py"])
    params = ctypes.c_char_p.in_dll(lib, "twsb_estimator_default_params")   # address only
    state = ctypes.create_string_buffer(256)
    rng = np.random.default_rng(3)
    est = ref.Estimator()
    for i in range(3000):
        pitch = 0.3 * np.sin(i / 300)
        row = dict(accel_forward=-9.81 * np.sin(pitch) + rng.normal(0, 0.3),
                   accel_up=9.81 * np.cos(pitch) + rng.normal(0, 0.3),
                   gyro_pitch=rng.normal(0, 0.5), phi_left=np.float32(0.01 * i + rng.normal(0, 1e-3)),
                   phi_right=np.float32(-0.01 * i))
        if i % 97 == 50:            # a failing IMU's sample: rejected, the last finite value held
            row["gyro_pitch"] = np.nan
        if i % 131 == 70:
            row["accel_up"], row["phi_left"] = np.inf, np.nan
        s, m = _Sensors(**{k: float(v) for k, v in row.items()}), _Measurement()
        if i == 0:
            lib.twsb_estimator_start(state, ctypes.byref(s),
                                     ctypes.cast(ctypes.addressof(params), ctypes.c_void_p))
            est.start(row)
        lib.twsb_estimator_step(state, ctypes.byref(s), ctypes.byref(m))
        want = est.step(row)
        for name, _ in _Measurement._fields_:     # bit for bit: atan2 is twsb_atan2f in both
            got, expect = np.float32(getattr(m, name)), np.float32(want[name])
            assert np.isfinite(got) and got.view(np.uint32) == expect.view(np.uint32), (i, name)
    assert "twsb_atan2f(" in files["twsb_estimator.c"] and "atan2f(" not in \
        files["twsb_estimator.c"].replace("twsb_atan2f(", "")
    assert "twsb_atan2f(" in files["twsb_estimator_ref.py"] and "arctan2" not in files["twsb_estimator_ref.py"]


@pytest.mark.parametrize("kind", ["complementary", "kalman"])
def test_estimator_holds_the_last_finite_sample(tmp_path, kind):
    # issue 26: one NaN gyro sample made the pitch NaN for good. A NaN field is now replaced by
    # its last finite value, in the C and in the reference alike: the step after a NaN sample
    # gives the same bits as the step with the held value, and later steps stay finite.
    require_tool("gcc")
    folder, files = firmware(tmp_path, f'[estimator]\nkind = "{kind}"\n')
    lib = _shared(folder, ["twsb_estimator.c"], "libest.so")
    ref = load_reference(files["twsb_estimator_ref.py"])
    params = ctypes.c_char_p.in_dll(lib, "twsb_estimator_default_params")
    upright = dict(accel_forward=-1.0, accel_up=9.7, gyro_pitch=0.2, phi_left=0.01, phi_right=0.02)
    bad = dict(upright, gyro_pitch=np.nan, accel_forward=np.inf)
    runs = {}
    for name, second in (("nan", bad), ("held", upright)):
        state, est = ctypes.create_string_buffer(256), ref.Estimator()
        lib.twsb_estimator_start(state, ctypes.byref(_Sensors(**upright)),
                                 ctypes.cast(ctypes.addressof(params), ctypes.c_void_p))
        est.start(upright)
        out = []
        for row in (upright, second, upright):
            m = _Measurement()
            lib.twsb_estimator_step(state, ctypes.byref(_Sensors(**row)), ctypes.byref(m))
            want = est.step(row)
            out.append([(getattr(m, n), float(want[n])) for n, _ in _Measurement._fields_])
        runs[name] = np.array(out)
    assert np.array_equal(runs["nan"], runs["held"])          # bit for bit, C and reference
    assert np.isfinite(runs["nan"]).all()
    assert np.allclose(runs["nan"][..., 0], runs["nan"][..., 1], rtol=1e-6, atol=1e-7)


def test_trajectory_c_follows_the_simulation_reference(tmp_path):
    require_tool("gcc")
    folder, _ = firmware(tmp_path, "[trajectory]\ndistance = -0.7\nstart = 0.5\n")
    lib = _shared(folder, ["twsb_trajectory.c"], "libtraj.so")
    ref = (ctypes.c_float * 3)()
    t = np.arange(0, 12, 0.001, dtype=np.float32)
    want = np.vstack(jerk_limited_reference(t.astype(float), -0.7, 0.5, 0.1, 0.4, 0.5))
    got = np.zeros_like(want)
    for i, ti in enumerate(t):
        lib.twsb_trajectory_sample(ctypes.c_float(ti), ref)
        got[:, i] = list(ref)
    assert np.abs(got - want).max() <= 2e-6      # float32 evaluation of the same knots
    assert want[0, -1] == -0.7 and np.abs(want[1]).max() > 0.2


# -- drivers against a register-level fake ---------------------------------------------

FAKE_MAIN = r"""
#include <string.h>
#include "twsb_board.h"
#include "twsb_stm32f4.h"
uint32_t twsb_fake_periph[0x80000u / 4u];
uint32_t twsb_fake_core[0x100000u / 4u];
twsb_app_t twsb_app;
void twsb_app_step(void) {}
void twsb_app_overrun(void) {}
uint32_t *fake_periph(uint32_t address) { return &twsb_fake_periph[(address - 0x40000000u) / 4u]; }
uint32_t *fake_core(uint32_t address) { return &twsb_fake_core[(address - 0xE0000000u) / 4u]; }
void fake_clear(void) { memset(twsb_fake_periph, 0, sizeof twsb_fake_periph); memset(&twsb_board, 0, sizeof twsb_board); }
"""


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    require_tool("gcc")
    tmp = tmp_path_factory.mktemp("fake")
    folder, _ = firmware(tmp)
    (folder / "fake.c").write_text(FAKE_MAIN)
    lib = _shared(folder, ["twsb_board.c", "twsb_drivers.c", "twsb_safety.c", "fake.c"], "libfake.so",
                  ["-DTWSB_FAKE_REGISTERS"])
    lib.fake_periph.restype = ctypes.POINTER(ctypes.c_uint32)
    lib.fake_core.restype = ctypes.POINTER(ctypes.c_uint32)
    lib.twsb_cycles.restype = ctypes.c_uint32
    return lib, F4.default_description()


def _reg(lib, address):
    return lib.fake_periph(ctypes.c_uint32(address))


def _board_state(lib):
    return (ctypes.c_uint32 * 5).in_dll(lib, "twsb_board")


def test_clock_tree_locks_and_programs_pll_flash_prescalers(fake):
    lib, board = fake
    lib.fake_clear()
    rcc_cr, cfgr = _reg(lib, 0x40023800), _reg(lib, 0x40023808)
    rcc_cr[0] = (1 << 17) | (1 << 25)        # HSERDY, PLLRDY as the hardware would set them
    cfgr[0] = 2 << 2                         # SWS = PLL
    lib.twsb_board_init()
    c = board.clock
    assert _reg(lib, 0x40023804)[0] == c.pllm | c.plln << 6 | (c.pllp // 2 - 1) << 16 | 1 << 22 | c.pllq << 24
    assert _reg(lib, 0x40023C00)[0] == 0x703                     # 3 wait states, caches, prefetch
    assert cfgr[0] & 3 == 2 and (cfgr[0] >> 10) & 7 == 0b101 and (cfgr[0] >> 13) & 7 == 0b100
    status, sysclk, pclk1, pclk2, timer = _board_state(lib)
    assert status & 1 == 0 and (sysclk, pclk1, pclk2, timer) == (100_000_000, 25_000_000, 50_000_000, 50_000_000)
    assert rcc_cr[0] & (1 << 16) and rcc_cr[0] & (1 << 24)     # HSEON, PLLON


def test_clock_falls_back_to_hsi_with_a_status_bit(fake):
    lib, _ = fake
    lib.fake_clear()
    lib.twsb_board_init()                    # nothing ever locks: the registers read back 0
    status, sysclk, pclk1, pclk2, timer = _board_state(lib)
    assert status & 1 and (sysclk, pclk1, pclk2, timer) == (16_000_000,) * 4
    assert status & 2                        # and the IMU did not answer


def test_a_watchdog_reset_is_reported_and_its_flags_cleared(fake):
    """RCC_CSR (RCC_BASE + 0x74) read at start: an IWDG or WWDG reset sets the board status's
    watchdog bit (4), a power-on or pin reset (PORRSTF, PINRSTF, BORRSTF) does not; RMVF is
    written so that the next reset reports its own cause; reset_flags keeps what was read."""
    lib, _ = fake
    for flags, watchdog in ((1 << 29, True), (1 << 30, True), (0b111 << 25, False)):
        lib.fake_clear()
        csr = _reg(lib, 0x40023874)
        csr[0] = flags
        lib.twsb_board_init()
        assert bool(_board_state(lib)[0] & 4) == watchdog, hex(flags)
        assert csr[0] & (1 << 24)
        assert (ctypes.c_uint32 * 7).in_dll(lib, "twsb_board")[6] == flags


def test_control_timer_period_from_the_running_clock(fake):
    lib, _ = fake
    for locked, clock in ((True, 50_000_000), (False, 16_000_000)):
        lib.fake_clear()
        if locked:
            _reg(lib, 0x40023800)[0] = (1 << 17) | (1 << 25)
            _reg(lib, 0x40023808)[0] = 2 << 2
        lib.twsb_board_init()
        lib.twsb_control_start()
        psc, arr = _reg(lib, 0x40000C28)[0], _reg(lib, 0x40000C2C)[0]
        assert (psc + 1) * (arr + 1) == clock * 0.001              # TIM5: 1 ms
        assert _reg(lib, 0x40000C0C)[0] & 1 and _reg(lib, 0x40000C00)[0] & 1   # UIE, CEN


def test_encoders_motors_and_imu_on_the_fake(fake):
    # the IMU's transfers, scaling and axis mapping: tests/test_i2c.py, on a model of the bus
    lib, board = fake
    lib.fake_clear()
    _reg(lib, 0x40005414)[0] = 0xFFFF & ~(0b111 << 8)  # I2C1 SR1: every flag up but the errors
    # A memory fake's DR reads back the last byte written: the read address 0xD1, which is
    # not the MPU-6050's WHO_AM_I (0x68), so init reports the IMU fault
    _reg(lib, 0x40023800)[0] = (1 << 17) | (1 << 25)
    _reg(lib, 0x40023808)[0] = 2 << 2
    lib.twsb_board_init()
    assert _board_state(lib)[0] == 2
    assert _reg(lib, 0x40000408)[0] == 3 and _reg(lib, 0x40010408)[0] == 3   # TIM3/8 encoder mode
    assert _reg(lib, 0x40005404)[0] == 25 and _reg(lib, 0x40005400)[0] & 1   # FREQ = PCLK1 MHz, PE
    s = _Sensors()
    _reg(lib, 0x40000424)[0] = 1320          # TIM3 CNT: one wheel turn forward (11 x 4 x 30)
    _reg(lib, 0x40010424)[0] = 0x10000 - 660  # TIM8 wrapped backwards half a turn, sign -1
    assert lib.twsb_encoders_read(ctypes.byref(s)) == 0
    assert s.phi_left == pytest.approx(2 * np.pi, rel=1e-6)
    assert s.phi_right == pytest.approx(np.pi, rel=1e-6)
    duty = (ctypes.c_float * 2)(0.25, 0.5)
    lib.twsb_motors_write(duty)
    top = 100_000_000 // 20_000               # TIM1 on APB2 /2: timer clock 100 MHz
    assert _reg(lib, 0x4001002C)[0] == top - 1
    assert _reg(lib, 0x40010034)[0] == top // 4 and _reg(lib, 0x40010038)[0] == top // 2
    assert _reg(lib, 0x40010044)[0] & (1 << 15)             # MOE
    # right motor sign -1: forward duty drives IN2 (PE12) high, IN1 (PE10) low; BSRR keeps the last write
    assert _reg(lib, 0x40021018)[0] == (1 << (12))
    lib.twsb_motors_off()
    assert _reg(lib, 0x40010034)[0] == 0 and _reg(lib, 0x40010038)[0] == 0


def test_the_break_input_cuts_the_outputs_in_hardware_and_latches(tmp_path):
    """motors.break_input (PE15, TIM1_BKIN on AF1): BDTR gets BKE (and BKP when active high)
    beside MOE and OSSI, the pin is an alternate-function input pulled to its inactive level,
    the break interrupt (TIM1_BRK_TIM9, IRQ 24) is enabled below the control timer; the
    interrupt turns the outputs off, masks itself, clears BIF, and sets the board status's
    BREAK bit (no re-arm clears it) and the safe state's."""
    require_tool("gcc")
    for active, bkp, pull in (("low", 0, 0b01), ("high", 1 << 13, 0b10)):
        folder, files = firmware(tmp_path, f'[motors]\nbreak_input = "PE15"\nbreak_active = "{active}"\n',
                                 name=f"brk_{active}")
        assert "#define TWSB_BOARD_NO_REARM (TWSB_BOARD_IMU_FAULT | TWSB_BOARD_BREAK)" in files["twsb_board.h"]
        (folder / "fake.c").write_text(FAKE_MAIN)
        lib = _shared(folder, ["twsb_board.c", "twsb_drivers.c", "twsb_safety.c", "fake.c"],
                      f"libbrk_{active}.so", ["-DTWSB_FAKE_REGISTERS"])
        lib.fake_periph.restype = ctypes.POINTER(ctypes.c_uint32)
        lib.fake_core.restype = ctypes.POINTER(ctypes.c_uint32)
        lib.fake_clear()
        _reg(lib, 0x40023800)[0] = (1 << 17) | (1 << 25)
        _reg(lib, 0x40023808)[0] = 2 << 2
        lib.twsb_board_init()
        bdtr, dier, sr = (_reg(lib, 0x40010000 + off) for off in (0x44, 0x0C, 0x10))
        assert bdtr[0] == (1 << 15) | (1 << 10) | (1 << 12) | bkp            # MOE OSSI BKE [BKP]
        assert dier[0] & (1 << 7)                                             # BIE
        gpioe = 0x40021000
        assert (_reg(lib, gpioe)[0] >> 30) & 3 == 0b10                        # MODER15: AF
        assert (_reg(lib, gpioe + 0x24)[0] >> 28) & 0xF == 1                  # AFR[1]: AF1
        assert (_reg(lib, gpioe + 0x0C)[0] >> 30) & 3 == pull                 # PUPDR15
        iser0 = lib.fake_core(ctypes.c_uint32(0xE000E100))
        assert iser0[0] & (1 << 24)
        assert lib.fake_core(ctypes.c_uint32(0xE000E400 + 24))[0] & 0xFF == 0x20
        duty = (ctypes.c_float * 2)(0.25, 0.5)
        lib.twsb_motors_write(duty)
        sr[0] |= 1 << 7                                   # the hardware: BIF, MOE cleared
        lib.TIM1_BRK_TIM9_IRQHandler()
        assert not sr[0] & (1 << 7) and not dier[0] & (1 << 7)
        assert not bdtr[0] & (1 << 15)
        assert _reg(lib, 0x40010034)[0] == 0 and _reg(lib, 0x40010038)[0] == 0   # CCR1, CCR2
        assert _board_state(lib)[0] & 8
        assert (ctypes.c_uint32 * 2).in_dll(lib, "twsb_app")[1] & 16          # safe: BREAK


# ST's CMSIS device header (STMicroelectronics/cmsis_device_f4, Include/stm32f407xx.h) and ARM's
# core_cm4.h (ARM-software/CMSIS_5, CMSIS/Core/Include), as read there: the address or bit of
# every register the safety layer adds. The generated header must define the same values.
CMSIS_FACTS = {
    "TWSB_IWDG": 0x40003000,                       # IWDG_BASE = APB1PERIPH_BASE + 0x3000
    "TWSB_DBGMCU": 0xE0042000,                     # DBGMCU_BASE
    "TWSB_SCB_SHCSR": 0xE000ED24,                  # SCB_BASE (SCS_BASE 0xE000E000 + 0xD00) + 0x024
    "TWSB_SCB_CFSR": 0xE000ED28, "TWSB_SCB_HFSR": 0xE000ED2C,
    "TWSB_SCB_SHCSR_MEMFAULTENA": 1 << 16,         # SCB_SHCSR_MEMFAULTENA_Pos 16
    "TWSB_SCB_SHCSR_BUSFAULTENA": 1 << 17,         # _Pos 17
    "TWSB_SCB_SHCSR_USGFAULTENA": 1 << 18,         # _Pos 18
    "TWSB_IWDG_SR_PVU": 1 << 0, "TWSB_IWDG_SR_RVU": 1 << 1,
    "TWSB_DBGMCU_APB1_FZ_TIM2_STOP": 1 << 0, "TWSB_DBGMCU_APB1_FZ_TIM3_STOP": 1 << 1,
    "TWSB_DBGMCU_APB1_FZ_TIM4_STOP": 1 << 2, "TWSB_DBGMCU_APB1_FZ_TIM5_STOP": 1 << 3,
    "TWSB_DBGMCU_APB1_FZ_IWDG_STOP": 1 << 12,
    "TWSB_DBGMCU_APB2_FZ_TIM1_STOP": 1 << 0, "TWSB_DBGMCU_APB2_FZ_TIM8_STOP": 1 << 1,
    "TWSB_TIM_BDTR_OSSI": 1 << 10, "TWSB_TIM_BDTR_MOE": 1 << 15,
    # TIM_BDTR_BKE_Pos 12, TIM_BDTR_BKP_Pos 13, TIM_DIER_BIE_Pos 7, TIM_SR_BIF_Pos 7
    "TWSB_TIM_BDTR_BKE": 1 << 12, "TWSB_TIM_BDTR_BKP": 1 << 13,
    "TWSB_TIM_DIER_BIE": 1 << 7, "TWSB_TIM_SR_BIF": 1 << 7,
    # GPIO_TypeDef (MODER OTYPER OSPEEDR PUPDR at 0x0C), GPIOx_PUPDR: GPIO_PUPDR_PUPD0_0 = 0x1
    # (pull-up), GPIO_PUPDR_PUPD0_1 = 0x2 (pull-down), GPIO_PUPDR_PUPDn_Pos = 2 n; TIM8 (the
    # default right encoder) at APB2PERIPH_BASE + 0x0400, RCC_APB2ENR_TIM8EN_Pos 1,
    # RCC_AHB1ENR_GPIOCEN_Pos 2 (GPIOC_BASE = AHB1PERIPH_BASE + 0x0800)
    "TWSB_GPIO_PUPDR_NONE": 0, "TWSB_GPIO_PUPDR_UP": 0x1, "TWSB_GPIO_PUPDR_DOWN": 0x2,
    "TWSB_TIM8": 0x40010400,
    "TWSB_USART_SR_RXNE": 1 << 5, "TWSB_USART_CR1_RE": 1 << 2, "TWSB_USART_CR1_RXNEIE": 1 << 5,
    # I2C_TypeDef at I2C1_BASE = APB1PERIPH_BASE + 0x5400; I2C_CR1_PE/START/STOP/ACK/SWRST_Pos
    # 0, 8, 9, 10, 15; I2C_SR1_SB/ADDR/BTF/RXNE/TXE/BERR/ARLO/AF_Pos 0, 1, 2, 6, 7, 8, 9, 10;
    # I2C_SR2_MSL/BUSY_Pos 0, 1; GPIO_MODER_MODER0_0 = 0x1 (output), _1 = 0x2 (alternate)
    "TWSB_I2C1": 0x40005400,
    "TWSB_I2C_CR1_PE": 1 << 0, "TWSB_I2C_CR1_START": 1 << 8, "TWSB_I2C_CR1_STOP": 1 << 9,
    "TWSB_I2C_CR1_ACK": 1 << 10, "TWSB_I2C_CR1_SWRST": 1 << 15,
    "TWSB_I2C_SR1_SB": 1 << 0, "TWSB_I2C_SR1_ADDR": 1 << 1, "TWSB_I2C_SR1_BTF": 1 << 2,
    "TWSB_I2C_SR1_RXNE": 1 << 6, "TWSB_I2C_SR1_TXE": 1 << 7, "TWSB_I2C_SR1_BERR": 1 << 8,
    "TWSB_I2C_SR1_ARLO": 1 << 9, "TWSB_I2C_SR1_AF": 1 << 10,
    "TWSB_I2C_SR2_MSL": 1 << 0, "TWSB_I2C_SR2_BUSY": 1 << 1,
    "TWSB_GPIO_MODER_OUTPUT": 0x1, "TWSB_GPIO_MODER_AF": 0x2,
    "TWSB_DWT_CYCCNT": 0xE0001004,                 # DWT_BASE 0xE0001000 + CYCCNT at 0x004
    # RM0090 21.4.1 (IWDG_KR): the keys; CMSIS names only the 16-bit field
    "TWSB_IWDG_KEY_RELOAD": 0xAAAA, "TWSB_IWDG_KEY_ACCESS": 0x5555, "TWSB_IWDG_KEY_START": 0xCCCC,
    # RCC_CSR_RMVF_Pos 24, RCC_CSR_IWDGRSTF_Pos 29, RCC_CSR_WWDGRSTF_Pos 30 (CSR at 0x74 in
    # RCC_TypeDef: test_a_watchdog_reset_is_reported_and_its_flags_cleared reads it there)
    "TWSB_RCC_CSR_RMVF": 1 << 24, "TWSB_RCC_CSR_IWDGRSTF": 1 << 29, "TWSB_RCC_CSR_WWDGRSTF": 1 << 30,
}
# struct layouts: field offsets as in IWDG_TypeDef (KR PR RLR SR) and DBGMCU_TypeDef
CMSIS_STRUCTS = {"twsb_iwdg_t": ["KR", "PR", "RLR", "SR"],
                 "twsb_dbgmcu_t": ["IDCODE", "CR", "APB1FZ", "APB2FZ"],
                 "twsb_i2c_t": ["CR1", "CR2", "OAR1", "OAR2", "DR", "SR1", "SR2", "CCR", "TRISE"]}


def _define_value(header, name):
    m = re.search(rf"#define {name} (.+)", header)
    assert m, name
    text = m.group(1).split("/*")[0].strip()
    inner = re.search(r"TWSB_(?:PERIPH|CORE)\((0x[0-9A-Fa-f]+)u\)", text)
    if inner:
        return int(inner.group(1), 16)
    return eval(text.replace("u", ""), {})


def test_safety_registers_match_cmsis(tmp_path):
    _, files = firmware(tmp_path)
    header = files["twsb_stm32f4.h"]
    for name, value in CMSIS_FACTS.items():
        assert _define_value(header, name) == value, name
    for struct, fields in CMSIS_STRUCTS.items():
        assert f"typedef struct {{ volatile uint32_t {', '.join(fields)}; }} {struct};" in header
    assert "volatile uint32_t MODER, OTYPER, OSPEEDR, PUPDR, IDR, ODR, BSRR, LCKR, AFR[2];" in header
    assert "#define TWSB_GPIO(port) ((twsb_gpio_t *)TWSB_PERIPH(0x40020000u + 0x400u * (uint32_t)(port)))" in header


def _pupdr(lib, port):
    return _reg(lib, 0x40020000 + 0x400 * "ABCDE".index(port) + 0x0C)[0]


def test_pulls_in_gpio_pupdr_on_the_fake(fake):
    # docs/board.md: the encoders' pins pulled up by default (encoders.*.pull), the I2C pins
    # pulled up, the rest none; PUPDR holds 2 bits a pin (01 up, 10 down; RM0090 8.4.4)
    lib, board = fake
    lib.fake_clear()
    lib.twsb_board_init()
    assert (board.encoders["right"].timer, board.encoders["right"].a, board.encoders["right"].b) \
        == ("TIM8", "PC6", "PC7")
    up = lambda *pins: sum(1 << (2 * p) for p in pins)
    assert _pupdr(lib, "B") == up(4, 5, 6, 9)             # left encoder PB4 PB5, I2C PB6 PB9
    assert _pupdr(lib, "C") == up(6, 7)                   # right encoder PC6 PC7
    assert _pupdr(lib, "A") == 0 and _pupdr(lib, "E") == 0   # UART, PWM and direction pins
    moder_c, afr_c = _reg(lib, 0x40020800)[0], _reg(lib, 0x40020820)[0]
    assert moder_c == (2 << 12) | (2 << 14) and afr_c == (3 << 24) | (3 << 28)   # AF3: TIM8


def test_pull_keys_reach_the_pin_table(tmp_path):
    _, files = firmware(tmp_path, '[encoders.left]\npull = "down"\n[encoders.right]\npull = "none"\n')
    c = files["twsb_drivers.c"]
    for pin, code in (("PB4", "DOWN"), ("PB5", "DOWN"), ("PC6", "NONE"), ("PC7", "NONE"),
                      ("PB6", "UP"), ("PA2", "NONE")):
        assert re.search(rf"TWSB_GPIO_PUPDR_{code} }}, /\* {pin} \*/", c), pin


LED_BOARD = '[encoders.right]\ntimer = "TIM4"\na = "PD12"\nb = "PD13"\n'


def test_led_pins_warn_on_one_line_and_still_emit(run_cli, tmp_path):
    path = tmp_path / "board.toml"
    path.write_text(LED_BOARD)
    status, _, err = run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", "stm32f4",
                             "--board-file", path, "--out", tmp_path / "fw")
    lines = err.strip().splitlines()
    assert status == 0 and len(lines) == 1, err
    assert lines[0].startswith("twsbgen: warning: ") and "PD12 (encoders.right.a, LD4 green)" in lines[0]
    assert "PD13 (encoders.right.b, LD3 orange)" in lines[0] and str(path) in lines[0]
    assert (tmp_path / "fw" / "twsb_drivers.c").exists()
    status, _, err = run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", "stm32f4",
                             "--out", tmp_path / "fw2")
    assert status == 0 and "warning" not in err           # the default pins avoid the LEDs


def test_fault_stop_watchdog_and_debug_freeze_on_the_fake(fake):
    lib, board = fake
    lib.fake_clear()
    tim1 = lambda off: _reg(lib, 0x40010000 + off)
    tim1(0x34)[0], tim1(0x38)[0] = 1234, 2345              # CCR1, CCR2: the motors driving
    tim1(0x44)[0] = (1 << 15) | (1 << 10)                  # BDTR: MOE, OSSI
    lib.twsb_outputs_off()
    assert tim1(0x34)[0] == 0 and tim1(0x38)[0] == 0
    assert tim1(0x44)[0] == 1 << 10                        # MOE cleared: outputs to idle (low)
    # direction pins PE7 PE8 (left) PE10 PE12 (right): BSRR's reset half, all four in one write
    assert _reg(lib, 0x40021018)[0] == sum(1 << (pin + 16) for pin in (7, 8, 10, 12))
    core = lambda a: lib.fake_core(ctypes.c_uint32(a))
    lib.twsb_faults_enable()
    assert core(0xE000ED24)[0] == 0b111 << 16              # MEMFAULTENA BUSFAULTENA USGFAULTENA
    assert core(0xE0042008)[0] == (1 << 3) | (1 << 12)     # APB1_FZ: TIM5 (control), IWDG
    assert core(0xE004200C)[0] == 1 << 0                   # APB2_FZ: TIM1 (motors)
    lib.twsb_watchdog_start()
    iwdg = lambda off: _reg(lib, 0x40003000 + off)
    assert iwdg(0x04)[0] == 3 and iwdg(0x08)[0] == 49      # /32 (1 ms a count), 50 ms at 1 ms
    assert iwdg(0x00)[0] == 0xAAAA                         # the last key: reload
    iwdg(0x00)[0] = 0
    lib.twsb_watchdog_feed()
    assert iwdg(0x00)[0] == 0xAAAA
    # the PWM set-up leaves OSSI on, so a cleared MOE drives the outputs low, not floating
    lib.fake_clear()
    _reg(lib, 0x40023800)[0] = (1 << 17) | (1 << 25)
    _reg(lib, 0x40023808)[0] = 2 << 2
    lib.twsb_board_init()
    assert tim1(0x44)[0] == (1 << 15) | (1 << 10)
    assert _reg(lib, 0x4000440C)[0] & ((1 << 2) | (1 << 5))  == (1 << 2) | (1 << 5)   # USART2 RE, RXNEIE


# -- the whole firmware in QEMU --------------------------------------------------------

def _sensor_log(n, seed=1):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    pitch = 0.05 * np.sin(k * 0.004)
    rows = np.column_stack([9.81 * np.sin(pitch) + rng.normal(0, 0.2, n),
                            9.81 * np.cos(pitch) + rng.normal(0, 0.2, n),
                            0.05 * 0.004e3 * np.cos(k * 0.004) + rng.normal(0, 0.02, n),
                            np.round(0.002 * k / 4.76e-3) * 4.76e-3,
                            np.round(0.002 * k / 4.76e-3) * 4.76e-3])
    return rows.astype(np.float32)


def _parse(text):
    lines = text.strip().splitlines()
    head, rows, end = lines[0].split(), [l.split() for l in lines[1:-1]], lines[-1].split()
    return int(head[1]), np.array(rows, dtype=float), end


@pytest.mark.slow
@pytest.mark.qemu
def test_firmware_boots_in_qemu_and_matches_the_host_build(tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make", "gcc"):
        require_tool(tool)
    folder, files = firmware(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    np.savetxt(run / "sensors.txt", _sensor_log(2000), fmt="%.9g")
    run_command(["make", "-s", "-C", str(folder), "replay-qemu", "replay-host"])
    emulated = run_command(["make", "-s", "-C", str(folder), "run-replay-qemu", f"REPLAY_DIR={run}"])
    host = run_command(["make", "-s", "-C", str(folder), "run-replay-host", f"REPLAY_DIR={run}"])
    q_status, q, q_end = _parse(emulated.stdout)
    h_status, h, h_end = _parse(host.stdout)
    assert len(q) == len(h) == 2000
    assert q_status & 1 and q_end == ["end", str(q_status), "0"]   # RCC reads 0: HSI fallback, no overrun
    # tick safe status torques duty estimates: the same bits (%.9g round-trips a float32); the
    # estimator and the controller call no libm function whose result could differ
    # (twsb_atan2f, twsb_powf, twsb_madd); the safety checks' newlib calls only set flags
    assert np.array_equal(q[:, :12], h[:, :12]) and not q[:, 1].any()
    # the control interrupt fires every period of emulated time (TIM2: 1 ns per count)
    period_ns = np.diff(q[:, 12])
    assert np.all(period_ns == 1_000_000), np.unique(period_ns)
    # instructions of the safety checks, estimator, trajectory, controller and duty map per
    # step (1 per ns under -icount shift=0): a small part of the 1 ms budget at 100 MHz
    # (100,000 cycles)
    compute = q[:, 13]
    assert 0 < np.median(compute) and compute.max() < 0.05 * 100_000


@pytest.mark.slow
@pytest.mark.qemu
def test_firmware_elf_sets_up_rcc_and_flash(tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    folder, files = firmware(tmp_path)
    run_command(["make", "-s", "-C", str(folder)])
    try:
        proc = subprocess.run(["qemu-system-arm", "-M", "netduinoplus2", "-nographic",
                               "-monitor", "none", "-serial", "null", "-icount", "shift=0,sleep=off",
                               "-d", "unimp", "-kernel", str(folder / "twsb_firmware.elf")],
                              capture_output=True, text=True, timeout=5)
        log = proc.stderr
    except subprocess.TimeoutExpired as exc:    # the firmware never exits: it runs the loop
        log = exc.stderr.decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
    pll = re.search(r"TWSB_RCC_PLLCFGR_VALUE (0x[0-9A-F]+)u", files["twsb_board.h"]).group(1)
    assert f"Flash Int: unimplemented device write (size 4, offset 0x000, value 0x{0x703:08x})" in log
    assert f"RCC: unimplemented device write (size 4, offset 0x004, value 0x{int(pll, 16):08x})" in log
    assert "RCC: unimplemented device read  (size 4, offset 0x000)" in log    # waits for HSERDY


@pytest.mark.slow
@pytest.mark.qemu
def test_makefile_hooks_and_cmake_project_build(tmp_path):
    for tool in ("arm-none-eabi-gcc", "make", "cmake"):
        require_tool(tool)
    folder, _ = firmware(tmp_path)
    # a user source with a warning builds (no -Werror on it); EXTRA_SRCS and local.mk hooks
    (folder / "robot_led.c").write_text("int robot_led(int unused) { return 0; }\n")
    (folder / "local.mk").write_text("EXTRA_CFLAGS = -DROBOT_LOCAL=1\n")
    proc = run_command(["make", "-C", str(folder), "EXTRA_SRCS=robot_led.c"])
    assert "robot_led.c" in proc.stdout and "-DROBOT_LOCAL=1" in proc.stdout
    assert (folder / "build/fw/user/robot_led.o").exists()
    build = tmp_path / "cmake"
    subprocess.run(["cmake", "-S", str(folder), "-B", str(build)], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    assert (build / "twsb_firmware.elf").exists()


@pytest.mark.slow
def test_duty_map_takes_the_back_emf_on_the_wheel_rate_relative_to_the_body(tmp_path):
    """A torque command's duty, V = tau Ra / kt + ke (wheel rate - pitch rate), over the
    supply: the motor turns with the body (the estimate's wheel rate is absolute). Checked on
    the host replay's printed rows (%.9g round-trips a float32) in float32, as twsb_app.c
    computes it (-ffp-contract=off)."""
    for tool in ("make", "gcc"):
        require_tool(tool)
    spec, controller = load_robot(EXAMPLES / "paper_sim.toml"), load_controller(EXAMPLES / "anpd_gains.toml")
    files = generate_c(spec, controller, F4)
    folder = write_files(files, tmp_path / "fw")
    run = tmp_path / "run"
    run.mkdir()
    # held still and upright for 1.2 s (calibration, arming; noisy, or the IMU reads stuck),
    # then the swinging log
    still = int(round(1.2 / controller.period))
    noise = np.random.default_rng(2).normal(0, [0.02, 0.02, 0.002, 0, 0], (still, 5))
    rest = (np.float32([0.0, 9.81, 0.0, 0.0, 0.0]) + noise).astype(np.float32)
    np.savetxt(run / "sensors.txt", np.vstack([rest, _sensor_log(1500)]), fmt="%.9g")
    run_command(["make", "-s", "-C", str(folder), "replay-host"])
    _, rows, _ = _parse(run_command(["make", "-s", "-C", str(folder), "run-replay-host",
                                     f"REPLAY_DIR={run}"]).stdout)
    board = F4.default_description()
    tm, f = board.torque_model, np.float32
    on = rows[:, 5] != 0
    assert on.sum() > 50 and np.abs(rows[on, 8]).max() > 0.01        # armed, the body turning
    for torque, duty, rate in ((3, 5, 9), (4, 6, 10)):
        volts = (rows[on, torque].astype(f) * (f(tm["resistance"]) / f(tm["torque_constant"]))
                 + f(tm["back_emf_constant"]) * (rows[on, rate].astype(f) - rows[on, 8].astype(f)))
        want = np.clip(volts * f(1 / float(f(board.supply_voltage))), f(-1), f(1))   # the printed 1/V
        assert np.array_equal(rows[on, duty].astype(f), want)
