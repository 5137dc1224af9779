"""The stm32f4 firmware's MPU-6050 driver against a register-level model of its bus
(tests/i2c_bus_fake.c: RM0090's I2C master, the MPU-6050, the pins, the cycle counter): the
reads and writes as RM0090 orders them, the 100 ms start-up wait, NACK, bus error and lost
arbitration cleared and retried, a busy bus cleared with nine clocks, a hung one given up at
its deadline in microseconds of the clock running; the same bus read in the background on the
event and error interrupts (imu.read = "interrupt"), the step only collecting and starting a
transfer (docs/board.md, "I2C")."""

import ctypes
import dataclasses
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from conftest import EXAMPLES, require_tool
from harness import Sensors, write_files
from twsbgen import boards
from twsbgen.boards.stm32f4.context import i2c_timing
from twsbgen.codegen.render import generate_c
from twsbgen.spec import load_controller, load_robot

FAKE = Path(__file__).with_name("i2c_bus_fake.c")
F4 = boards.get("stm32f4")
RCC_CR, RCC_CFGR = 0x40023800, 0x40023808
I2C1_SR1, I2C1_CR1 = 0x40005414, 0x40005400
GPIOB_MODER = 0x40020400


class I2cCounts(ctypes.Structure):     # twsb_i2c_counts_t, twsb_board.h
    _fields_ = [(n, ctypes.c_uint32) for n in ("nacks", "bus_errors", "arbitration_lost", "busy",
                                               "timeouts", "retries", "recoveries", "failed")]


def _library(folder, read):
    """The driver of the default board at the experiment robot's 1 ms period (the tightest
    deadline), its IMU read ``read`` ("polled" or "interrupt"), built against the fake bus."""
    require_tool("gcc")
    spec = load_robot(EXAMPLES / "experiment.toml")
    board = F4.default_description()
    board = dataclasses.replace(board, imu=dataclasses.replace(board.imu, read=read))
    write_files(generate_c(spec, load_controller(EXAMPLES / "experiment_gains.toml"), F4,
                           description=board), folder)
    shutil.copy(FAKE, folder / FAKE.name)
    lib = folder / "libi2c.so"
    subprocess.run(["gcc", "-std=c99", "-O1", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror",
                    "-DTWSB_FAKE_REGISTERS", "-DTWSB_FAKE_BUS", "-I", str(folder),
                    *[str(folder / f) for f in ("twsb_board.c", "twsb_drivers.c", "twsb_safety.c",
                                                FAKE.name)], "-lm", "-o", str(lib)], check=True)
    lib = ctypes.CDLL(str(lib))
    lib.fake_periph.restype = ctypes.POINTER(ctypes.c_uint32)
    lib.fake_mpu.restype = ctypes.POINTER(ctypes.c_uint8)
    lib.fake_cycles.restype = ctypes.c_uint32
    lib.fake_get.argtypes = [ctypes.c_char_p]
    lib.fake_set.argtypes = [ctypes.c_char_p, ctypes.c_int]
    return lib, board


@pytest.fixture(scope="module")
def bus(tmp_path_factory):
    return _library(tmp_path_factory.mktemp("i2c"), "polled")


@pytest.fixture(scope="module")
def background(tmp_path_factory):
    return _library(tmp_path_factory.mktemp("i2c_interrupt"), "interrupt")


class Bus:
    def __init__(self, lib):
        self.lib = lib

    def __getitem__(self, name):
        return self.lib.fake_get(name.encode())

    def __setitem__(self, name, value):
        assert self.lib.fake_set(name.encode(), value) == 0, name

    def reg(self, address):
        return self.lib.fake_periph(ctypes.c_uint32(address))

    @property
    def counts(self):
        return I2cCounts.in_dll(self.lib, "twsb_i2c_counts")

    def read(self):
        s = Sensors()
        return self.lib.twsb_imu_read(ctypes.byref(s)), s

    def clean(self):
        """RM0090's order kept: no CR1 write while a STOP is pending (27.6.1), the last byte
        NACKed, every byte received read, no flag cleared the wrong way."""
        return all(self[k] == 0 for k in ("cr1_while_stop_pending", "acked_last",
                                           "unread_bytes", "misuse"))


# 14 bytes from ACCEL_XOUT_H: accel x, y, z, temperature, gyro x, y, z (big-endian int16)
DATA = struct.pack(">7h", 1200, -300, 8000, 0, 40, -650, 7)


def boot(lib, locked=True, **faults):
    """A fresh bus and MPU-6050 (faults set before power-on), then twsb_board_init."""
    lib.fake_clear()
    b = Bus(lib)
    mpu = lib.fake_mpu()
    for i, byte in enumerate(DATA):
        mpu[0x3B + i] = byte
    if locked:                              # HSE and PLL lock: 100 MHz, else the 16 MHz HSI
        b.reg(RCC_CR)[0] = (1 << 17) | (1 << 25)
        b.reg(RCC_CFGR)[0] = 2 << 2
    b["byte_cycles"] = (100 if locked else 16) * 9 * 10 ** 6 // 400_000   # 9 clocks at 400 kHz
    for k, v in faults.items():
        b[k] = v
    lib.twsb_board_init()
    return b


def status(lib):
    return (ctypes.c_uint32 * 6).in_dll(lib, "twsb_board")[0]


def test_reads_the_mpu6050_as_rm0090s_master_receiver(bus):
    lib, board = bus
    b = boot(lib)
    assert status(lib) == 0                                    # WHO_AM_I 0x68, configured
    mpu = lib.fake_mpu()
    assert (mpu[0x6B], mpu[0x19], mpu[0x1A], mpu[0x1B], mpu[0x1C]) == (0x01, 0, 0x01, 1 << 3, 1 << 3)
    # the MPU-6050's 100 ms from power-up before its first access, on the 100 MHz DWT count
    assert b["first_start_cycle"] >= 100_000 * 100
    ok, s = b.read()
    # WHO_AM_I and the 14-byte read: START, repeated START; five register writes: one START
    assert ok == 0 and b.clean() and b["starts"] == 2 + 5 + 2
    lsb_a, lsb_g = board.imu.accel_lsb, board.imu.gyro_lsb     # forward +x, left +y, up +z
    assert s.accel_forward == pytest.approx(1200 * lsb_a, rel=1e-6)
    assert s.accel_up == pytest.approx(8000 * lsb_a, rel=1e-6)
    assert s.gyro_pitch == pytest.approx(-650 * lsb_g, rel=1e-6)
    assert all(getattr(b.counts, n) == 0 for n, _ in I2cCounts._fields_)


def test_a_nack_is_cleared_and_retried(bus):
    # issue 26: the NACK flag was never cleared, so one NACK failed every later wait
    lib, _ = bus
    b = boot(lib)
    b["nack_address"] = 1
    ok, s = b.read()
    assert ok == 0 and s.accel_up != 0 and b.clean()
    c = b.counts
    assert (c.nacks, c.retries, c.failed, c.recoveries) == (1, 1, 0, 0)
    assert b.reg(I2C1_SR1)[0] & (1 << 10) == 0                # AF cleared (rc_w0)
    b["nack_address"] = 3                                      # every try of one read
    assert b.read()[0] != 0 and b.counts.failed == 1
    ok, _ = b.read()                                           # the next read is good again
    assert ok == 0 and b.clean()


@pytest.mark.parametrize("fault, count", [("arlo", "arbitration_lost"), ("berr", "bus_errors")])
def test_arbitration_loss_and_bus_error_reset_and_retry(bus, fault, count):
    lib, _ = bus
    b = boot(lib)
    resets = b["resets"]
    b[fault] = 1
    ok, s = b.read()
    assert ok == 0 and s.accel_up != 0 and b.clean()
    c = b.counts
    assert getattr(c, count) == 1 and c.retries == 1 and c.failed == 0
    assert c.recoveries == 0 and b["scl_clocks"] == 0          # the bus was free: no bus clear
    assert b["resets"] == resets + 1                           # SWRST, set up again
    assert b.reg(I2C1_SR1)[0] & (0b111 << 8) == 0              # BERR ARLO AF cleared


@pytest.mark.parametrize("held", [9, 3])
def test_a_busy_bus_is_cleared_with_up_to_nine_clocks(bus, held):
    # a slave left holding SDA low (reset mid-read): SR2 BUSY before the START; SCL clocked as
    # a GPIO until it lets go, then a START and a STOP, the pins back to I2C, the read retried
    lib, _ = bus
    b = boot(lib, hold_sda=held)
    assert status(lib) == 0 and b.clean()
    c = b.counts
    assert (c.busy, c.recoveries, b["scl_clocks"]) == (1, 1, held)
    assert (b["line_starts"], b["line_stops"]) == (1, 1)
    moder = b.reg(GPIOB_MODER)[0]
    assert (moder >> 12) & 3 == 2 and (moder >> 18) & 3 == 2   # PB6, PB9 alternate function
    assert b.reg(I2C1_CR1)[0] & 1                              # PE: set up again
    ok, _ = b.read()
    assert ok == 0


def test_a_busy_bus_in_the_step_is_cleared_and_read_within_the_deadline(bus):
    # in the 1 ms step: the wait for the bus (100 us), its clearing and a whole retry fit in
    # the deadline (3/4 of the period)
    lib, board = bus
    b = boot(lib)
    b["hold_sda"] = 9
    start = lib.fake_cycles()
    assert b.read()[0] == 0 and b.clean()
    assert lib.fake_cycles() - start <= i2c_timing(board, 0.001)["deadline_us"] * 100
    c = b.counts
    assert (c.busy, c.recoveries, c.retries, b["scl_clocks"]) == (1, 1, 1, 9)


@pytest.mark.parametrize("locked, mhz", [(True, 100), (False, 16)])
def test_a_hung_bus_gives_up_at_the_deadline_in_us(bus, locked, mhz):
    # SCL held low: nothing completes. The read ends by its deadline, measured on the DWT at
    # the clock running (100 MHz, or the HSI after a fallback): the same microseconds
    lib, board = bus
    timing = i2c_timing(board, 0.001)
    b = boot(lib, locked=locked)
    assert status(lib) & 2 == 0
    b["hang"] = 1
    start = lib.fake_cycles()
    assert b.read()[0] != 0
    us = (lib.fake_cycles() - start) / mhz
    assert timing["deadline_us"] == 750 and timing["wait_us"] == 100
    assert timing["wait_us"] <= us <= timing["deadline_us"] + 150, us   # a bus clear past it
    assert b.counts.timeouts + b.counts.busy >= 1 and b.counts.failed == 1
    b["hang"] = 0
    assert b.read()[0] == 0                                    # the bus back: reads again


# -- imu.read = "interrupt": the read in the background ---------------------------------------

def serve(b, idle=200):
    """The interrupts served until the bus has been quiet for ``idle`` accesses; the model's
    cycles that took."""
    start = b.lib.fake_cycles()
    b.lib.fake_interrupts(idle)
    return b.lib.fake_cycles() - start


def test_the_background_read_runs_on_interrupts_and_the_step_never_waits(background):
    lib, board = background
    auto = F4.default_description()                            # imu.read = "auto", 400 kHz
    assert auto.imu_read(0.001) == "interrupt" and auto.imu_read(0.01) == "polled"
    assert auto.imu_latency(0.001) == 1 and auto.imu_latency(0.01) == 0
    b = boot(lib)
    assert status(lib) == 0 and b["starts"] == 2 + 5 + 1       # init, then the first read's START
    bus_cycles = serve(b)                                      # the transfer, on its interrupts
    assert b.clean() and b["starts"] == 2 + 5 + 2 and b["stops"] >= 7
    start = lib.fake_cycles()
    ok, s = b.read()                                           # the step: collect, start the next
    step_cycles = lib.fake_cycles() - start
    lsb_a, lsb_g = board.imu.accel_lsb, board.imu.gyro_lsb
    assert ok == 0 and s.accel_up == pytest.approx(8000 * lsb_a, rel=1e-6)
    assert s.accel_forward == pytest.approx(1200 * lsb_a, rel=1e-6)
    assert s.gyro_pitch == pytest.approx(-650 * lsb_g, rel=1e-6)
    # at 100 MHz: the transfer takes ~0.4 ms of bus time, the step's part of it a few us
    assert bus_cycles > 30_000 and step_cycles < 1_000, (bus_cycles, step_cycles)
    assert b["starts"] == 2 + 5 + 3                            # the next one started
    serve(b)
    assert b.read()[0] == 0 and b.clean()
    assert all(getattr(b.counts, n) == 0 for n, _ in I2cCounts._fields_)


def test_a_transfer_still_running_at_the_step_is_a_timeout_and_the_next_one_reads(background):
    lib, _ = background
    b = boot(lib)
    assert b.read()[0] != 0                                    # nothing served: still running
    assert (b.counts.timeouts, b.counts.failed) == (1, 1)
    serve(b)
    assert b.read()[0] == 0 and b.clean()                      # the restarted one was good


def test_a_nack_in_the_background_is_retried_from_its_interrupt(background):
    lib, _ = background
    b = boot(lib)
    b["nack_address"] = 1                                      # the first read's address byte
    serve(b)
    ok, s = b.read()
    assert ok == 0 and s.accel_up != 0 and b.clean()
    c = b.counts
    assert (c.nacks, c.retries, c.failed, c.recoveries) == (1, 1, 0, 0)
    b["nack_address"] = 3                                      # every try of the next read
    serve(b)
    assert b.read()[0] != 0 and b.counts.failed == 1
    serve(b)
    assert b.read()[0] == 0 and b.clean()


@pytest.mark.parametrize("fault, count", [("arlo", "arbitration_lost"), ("berr", "bus_errors")])
def test_arbitration_loss_and_bus_error_in_the_background_reset_and_retry(background, fault, count):
    lib, _ = background
    b = boot(lib)
    serve(b)
    resets = b["resets"]
    b[fault] = 1
    assert b.read()[0] == 0                                    # collects; the next one meets it
    serve(b)
    ok, s = b.read()
    assert ok == 0 and s.accel_up != 0 and b.clean()
    c = b.counts
    assert getattr(c, count) == 1 and c.retries == 1 and c.failed == 0 and c.recoveries == 0
    assert b["resets"] == resets + 1 and b["scl_clocks"] == 0  # SWRST, no bus clear


def test_a_busy_bus_fails_one_sample_and_is_cleared_by_the_next_step(background):
    lib, _ = background
    b = boot(lib)
    serve(b)
    b["hold_sda"] = 9                                          # a slave holds SDA after this read
    assert b.read()[0] == 0                                    # collected; the next START: busy
    assert (b.counts.busy, b.counts.failed) == (1, 1)
    assert b.read()[0] != 0                                    # the failed one; the bus cleared
    assert (b.counts.recoveries, b["scl_clocks"]) == (1, 9)
    serve(b)
    assert b.read()[0] == 0 and b.clean()


def test_a_hung_bus_fails_the_sample_without_holding_the_step(background):
    lib, board = background
    b = boot(lib)
    serve(b)
    b["hang"] = 1
    assert b.read()[0] == 0                                    # collected; the next START hangs
    serve(b)
    start = lib.fake_cycles()
    assert b.read()[0] != 0 and b.counts.timeouts + b.counts.busy >= 1 and b.counts.failed >= 1
    # no wait for the bus in the step but the bus clear's (nine clocks, START, STOP: 0.13 ms)
    # and a STOP's, against the polled read's 750 us deadline
    assert (lib.fake_cycles() - start) / 100 <= 250, (lib.fake_cycles() - start) / 100
    b["hang"] = 0
    for _ in range(2):                                         # the START requested while hung
        serve(b)
        if b.read()[0] == 0:
            break
    else:
        pytest.fail("the bus came back but the background read did not")


def test_the_encoders_are_held_with_the_imu_sample(background):
    # the IMU's sample is a period old when the step gets it, so the encoders' counts are too
    lib, _ = background
    b = boot(lib)
    tim3_cnt, tim8_cnt = 0x40000424, 0x40010424                # left TIM3, right TIM8 CNT
    seen = []
    for count in (0, 40, 100):
        b.reg(tim3_cnt)[0] = count
        b.reg(tim8_cnt)[0] = count
        s = Sensors()
        assert lib.twsb_encoders_read(ctypes.byref(s)) == 0
        seen.append(s.phi_left)
    per_count = seen[2] / 40
    assert seen[0] == 0 and seen[1] == 0 and seen[2] == pytest.approx(40 * per_count)
