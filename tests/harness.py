"""The tests' and benchmarks' harness (not part of the package): run the generated controller three ways, on the same input vectors, to compare them:

- :class:`HostController`: twsb_controller.c built with the system gcc (by default
  -std=c99 -O2 -Wall -Wextra -Wconversion -Wdouble-promotion -Werror -ffp-contract=off; any
  flags give the same bits, tests/test_cflags.py) as a shared library, called through ctypes;
- :func:`load_reference`: the generated Python reference (numpy float32);
- :func:`run_qemu`: the qemu board's firmware in qemu-system-arm (Cortex-M4F, semihosting),
  which also counts the instructions of each step;
- :func:`run_simavr`: the simavr board's firmware on an emulated ATmega328P (libsimavr), which
  also counts the clock cycles of each step.

A vector is one row of 10 numbers: ``reset`` (1: twsb_controller_init before this step), the
six measurement fields and the three reference fields, in struct order (rad, rad/s, m, m/s,
m/s^2). Every function takes and returns numpy arrays: outputs are (N, 2) torques and (N,)
status bits. :func:`closed_loop` runs the host controller in the loop with the CasADi plant
(software in the loop).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import subprocess
import tempfile
import types
from pathlib import Path

import numpy as np

from twsbgen.errors import TwsbError

MEASUREMENT = ("phi_left", "phi_right", "phi_left_dot", "phi_right_dot", "pitch", "pitch_rate")
REFERENCE = ("position", "velocity", "acceleration")
HOST_CFLAGS = ["-std=c99", "-O2", "-fPIC", "-Wall", "-Wextra", "-Wconversion",
               "-Wdouble-promotion", "-Werror", "-ffp-contract=off"]
STATUS_SATURATED, STATUS_FALLEN, STATUS_INVALID_INPUT, STATUS_INVALID_PARAMS = 1, 2, 4, 8


class _Measurement(ctypes.Structure):
    _fields_ = [(name, ctypes.c_float) for name in MEASUREMENT]


class _Reference(ctypes.Structure):
    _fields_ = [(name, ctypes.c_float) for name in REFERENCE]


class _Command(ctypes.Structure):
    _fields_ = [("torque_left", ctypes.c_float), ("torque_right", ctypes.c_float),
                ("status", ctypes.c_uint32)]


# Set by an enclosing make (e.g. `make test`): a sub-make that inherits them prints
# "make[1]: Entering directory" on stdout, into the qemu results, and joins the outer jobserver.
MAKE_ENVIRONMENT = ("MAKEFLAGS", "MAKELEVEL", "MFLAGS", "MAKEOVERRIDES")


def run_command(command, cwd=None, timeout=600):
    """Run a build or emulator command as if typed at a shell, not from inside another make
    (a test suite started by `make -C DIR test` would otherwise have its sub-makes print
    "Entering directory" into the output a test parses); TwsbError with the output on failure."""
    env = {k: v for k, v in os.environ.items() if k not in MAKE_ENVIRONMENT}
    # The output goes to files, not pipes: QEMU's -nographic stdio makes its stdout
    # non-blocking, so on a loaded machine a pipe the reader has not emptied yet refused a
    # semihosting write (EAGAIN) and the firmware's later lines were lost; a file never does.
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.run(command, cwd=cwd, stdout=out, stderr=err, timeout=timeout,
                              stdin=subprocess.DEVNULL, env=env)
        out.seek(0)
        err.seek(0)
        proc.stdout = out.read().decode(errors="replace")
        proc.stderr = err.read().decode(errors="replace")
    if proc.returncode != 0:
        raise TwsbError(f"{' '.join(map(str, command))} failed ({proc.returncode}):\n"
                        f"{proc.stdout}{proc.stderr}")
    return proc


def write_files(files: dict, folder) -> Path:
    """Write {name: text} into ``folder`` (created); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


def replay_host(tmp, files, rows, lines=None, cflags=""):
    """The firmware's step built for the host (the replay layer) and run on ``rows`` (sensor
    samples, an optional event column), ``lines`` ({row: UART line}) sent as event 6: its result
    lines as an array (tick safe status torques duty pitch ... position started cycles stage).
    ``cflags``: EXTRA_CFLAGS of the build (e.g. -DTWSB_REPLAY_BOARD_STATUS=4u, a reset cause)."""
    from twsbgen.sil import EVENT_COMMAND
    lines = lines or {}
    folder = write_files(files, Path(tmp) / "fw")
    run = Path(tmp) / "run"
    run.mkdir(exist_ok=True)
    with open(run / "sensors.txt", "w") as f:
        for i, row in enumerate(rows):
            values = " ".join(f"{float(np.float32(v)):.9g}" for v in row[:5])
            event = EVENT_COMMAND if i in lines else (int(row[5]) if len(row) > 5 else 0)
            f.write(values + (f" {event}" if event else "")
                    + (f" {lines[i]}" if i in lines else "") + "\n")
    run_command(["make", "-s", "-C", str(folder), "replay-host", f"EXTRA_CFLAGS={cflags}"])
    out = run_command(["make", "-s", "-C", str(folder), "run-replay-host", f"REPLAY_DIR={run}"])
    return np.array([l.split() for l in out.stdout.strip().splitlines()[1:-1]], dtype=float)


class HostController:
    """twsb_controller.c of ``folder`` compiled with gcc into a shared library, via ctypes.

    parameter_names: the twsb_params_t fields in order (Program.parameter_names), so that
    :meth:`run` can pass parameters other than twsb_default_params.
    """

    def __init__(self, folder, parameter_names, cc="gcc", extra_flags=(), flags=None,
                 name="libtwsb_controller_test.so"):
        folder = Path(folder)
        self.library_path = folder / name      # one per build: dlopen returns a loaded path's
        run_command([cc, *(HOST_CFLAGS if flags is None else flags), *extra_flags, "-shared",
                     str(folder / "twsb_controller.c"), "-lm", "-o", str(self.library_path)])
        self.lib = ctypes.CDLL(str(self.library_path))
        self.lib.twsb_controller_init.restype = ctypes.c_uint32
        self.lib.twsb_controller_step.restype = None
        self.parameter_names = list(parameter_names)
        self._Params = type("twsb_params_t", (ctypes.Structure,),
                            {"_fields_": [(n, ctypes.c_float) for n in self.parameter_names]})
        self.default_params = self._Params.in_dll(self.lib, "twsb_default_params")
        self.state = ctypes.create_string_buffer(4096)   # > sizeof(twsb_controller_t)

    def params(self, values: dict | None = None):
        """A twsb_params_t: the defaults with ``values`` (name -> number) replaced."""
        p = self._Params()
        ctypes.memmove(ctypes.byref(p), ctypes.byref(self.default_params), ctypes.sizeof(p))
        for name, value in (values or {}).items():
            setattr(p, name, value)
        return p

    def init(self, params=None):
        p = self.default_params if params is None else params
        return self.lib.twsb_controller_init(self.state, ctypes.byref(p))

    def step(self, measurement, reference):
        """One step with 6 + 3 numbers; returns (torque_left, torque_right, status)."""
        m, r, out = _Measurement(*measurement), _Reference(*reference), _Command()
        self.lib.twsb_controller_step(self.state, ctypes.byref(m), ctypes.byref(r),
                                      ctypes.byref(out))
        return out.torque_left, out.torque_right, out.status

    def run(self, vectors, params=None):
        """Vectors (N, 10) -> torques (N, 2), status (N,); init before the first and on reset."""
        vectors = np.asarray(vectors, dtype=np.float64)
        torques, status = np.zeros((len(vectors), 2)), np.zeros(len(vectors), dtype=np.int64)
        p = self.params(params) if isinstance(params, dict) else params
        self.init(p)
        for i, row in enumerate(vectors):
            if row[0]:
                self.init(p)
            left, right, st = self.step(row[1:7], row[7:10])
            torques[i], status[i] = (left, right), st
        return torques, status


def load_reference(source: str, split_madd: bool = False) -> types.ModuleType:
    """The generated twsb_controller_ref.py (its text) as a module; ``split_madd``: as an AVR
    build computes it (no FMA unit: twsb_madd rounds the product, then the sum)."""
    from twsbgen.sil import load_module
    return load_module(source, "twsb_controller_ref", split_madd)


# The AVR's arithmetic (templates/c/fmaf.c.j2): its builds compute twsb_madd as the rounded
# product, then the sum; a host build gets those bits with this define. (The arduino family's
# description says so itself, split_madd, for sil.FirmwareReference.)
SPLIT_MADD_FLAGS = ("-DTWSB_SPLIT_MADD",)


def run_reference(module, vectors, params=None):
    """The Python reference on vectors (N, 10) -> torques (N, 2), status (N,)."""
    values = dict(module.DEFAULT_PARAMS, **(params or {}))
    controller = module.Controller(values)
    torques, status = np.zeros((len(vectors), 2)), np.zeros(len(vectors), dtype=np.int64)
    for i, row in enumerate(np.asarray(vectors, dtype=np.float64)):
        if row[0]:
            controller.init(values)
        out = controller.step(dict(zip(MEASUREMENT, row[1:7])), dict(zip(REFERENCE, row[7:10])))
        torques[i] = out["torque_left"], out["torque_right"]
        status[i] = out["status"]
    return torques, status


def write_vectors(path, vectors):
    """vectors.txt for the qemu and simavr boards: reset and 9 numbers a line, %.9g (float32 round trip)."""
    lines = ["# reset phi_left phi_right phi_left_dot phi_right_dot pitch pitch_rate "
             "position velocity acceleration"]
    for row in np.asarray(vectors, dtype=np.float64):
        lines.append(" ".join([str(int(row[0]))] + [_g9(v) for v in row[1:]]))
    Path(path).write_text("\n".join(lines) + "\n")


def _g9(value):
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return format(float(np.float32(value)), ".9g")


def build_qemu(folder, make="make"):
    """Build twsb_qemu.elf in a folder written by emit-c --board qemu."""
    run_command([make, "-s", "-C", str(folder)])
    return Path(folder) / "twsb_qemu.elf"


def run_qemu_main(spec, controller, folder, main_source, files=None, make="make"):
    """Emit the qemu board of ``spec`` and ``controller`` into ``folder``, put ``main_source``
    in place of its main_qemu.c (and ``files``, {name: text}, beside it), build and run it;
    returns (folder, the rows it printed, split into words). Test mains that sweep a function
    on the target print one row per result."""
    from twsbgen import boards
    from twsbgen.codegen.render import generate_c
    folder = write_files(generate_c(spec, controller, boards.get("qemu")), folder)
    for name, text in {**(files or {}), "main_qemu.c": main_source}.items():
        (folder / name).write_text(text)
    build_qemu(folder, make)
    proc = run_command([make, "-s", "-C", str(folder), "run", f"VECTORS_DIR={folder.resolve()}"])
    return folder, [line.split() for line in proc.stdout.splitlines() if line.strip()]


def fnv_hash(values) -> int:
    """FNV-1a over the bits of float32 ``values``, as the test mains hash a sweep on the target."""
    h = 1469598103934665603
    for b in np.asarray(values, dtype=np.float32).view(np.uint32).tolist():
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def run_qemu(folder, vectors, work=None, make="make", timeout=600):
    """Run the qemu board's firmware on ``vectors``: torques (N, 2), status (N,),
    instructions (N,) executed by each twsb_controller_step (call overhead subtracted)."""
    folder = Path(folder)
    work = Path(work) if work is not None else folder / "run"
    work.mkdir(parents=True, exist_ok=True)
    write_vectors(work / "vectors.txt", vectors)
    build_qemu(folder, make)
    proc = run_command([make, "-s", "-C", str(folder), "run", f"VECTORS_DIR={work.resolve()}"],
                timeout=timeout)
    return _qemu_results(proc, vectors)


QEMU_CPU = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
QEMU_COMMAND = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-semihosting-config",
                "enable=on,target=native", "-icount", "shift=0", "-kernel"]


def qemu_variant(folder, cflags, name, cc="arm-none-eabi-gcc"):
    """twsb_qemu.elf of a qemu board ``folder`` (built once with its Makefile) with its
    twsb_controller.c compiled again with ``cflags`` (plus the Cortex-M4F's, as a user's IDE
    would), linked as the Makefile links: folder/name/twsb_qemu.elf. Returns its path."""
    folder = Path(folder)
    build_qemu(folder)
    out = folder / name
    out.mkdir(parents=True, exist_ok=True)
    obj = out / "twsb_controller.o"
    run_command([cc, *QEMU_CPU, *cflags, f"-I{folder}", "-c", str(folder / "twsb_controller.c"),
                 "-o", str(obj)])
    elf = out / "twsb_qemu.elf"
    run_command([cc, *QEMU_CPU, "-T", str(folder / "stm32f407vg.ld"), "--specs=rdimon.specs",
                 "-Wl,--gc-sections", str(obj), str(folder / "main_qemu.o"),
                 str(folder / "startup_stm32f407.o"), "-lm", "-o", str(elf)])
    return elf


def run_qemu_elf(elf, vectors, work, timeout=600):
    """:func:`run_qemu` for an ELF of :func:`qemu_variant`, run in ``work`` (its vectors.txt)."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    write_vectors(work / "vectors.txt", vectors)
    proc = run_command([*QEMU_COMMAND, str(Path(elf).resolve())], cwd=work, timeout=timeout)
    return _qemu_results(proc, vectors)


def _qemu_results(proc, vectors):
    rows = [line.split() for line in proc.stdout.splitlines() if line.strip()]
    if len(rows) != len(vectors):
        raise TwsbError(f"qemu printed {len(rows)} results for {len(vectors)} vectors:\n"
                        f"{proc.stderr}")
    # %.9g names a float32 exactly: round the parsed doubles back to it.
    torques = np.array([[float(r[0]), float(r[1])] for r in rows]).astype(np.float32).astype(float)
    status = np.array([int(r[2]) for r in rows], dtype=np.int64)
    instructions = np.array([int(r[3]) for r in rows], dtype=np.int64)
    return torques, status, instructions


def host_against_reference(result, folder, count, seed):
    """A generated controller (codegen.render.generate's result) built on the host and its
    Python reference on the same edge and ``count`` random vectors: ((torques, status) of the
    C, (torques, status) of the reference)."""
    host = HostController(write_files(result.controller, folder), result.program.parameter_names)
    reference = load_reference(result.reference["twsb_controller_ref.py"])
    params = dict(reference.DEFAULT_PARAMS)
    vectors = np.vstack([edge_vectors(params), random_vectors(count, seed, params)])
    return host.run(vectors), run_reference(reference, vectors)


def qemu_against_reference(spec, controller, reference_source, work, count, seed):
    """Emit ``controller`` for the qemu board into ``work``, run it on the edge vectors plus
    ``count`` random ones (``seed``) and the Python reference (``reference_source``, the text of
    twsb_controller_ref.py) on the same vectors. Returns (vectors, bad rows where the two disagree
    beyond :func:`agree`'s tolerance, qemu (torques, status, instructions), reference (torques,
    status))."""
    return _against_reference("qemu", run_qemu, spec, controller, reference_source, work, count,
                              seed)


def simavr_against_reference(spec, controller, reference_source, work, count, seed):
    """:func:`qemu_against_reference` on the simavr board (ATmega328P): the third item is
    simavr's (torques, status, cycles)."""
    return _against_reference("simavr", run_simavr, spec, controller, reference_source, work,
                              count, seed)


def _against_reference(board, run, spec, controller, reference_source, work, count, seed):
    from twsbgen import boards
    from twsbgen.codegen.render import generate_c
    work = Path(work)
    folder = write_files(generate_c(spec, controller, boards.get(board)), work / board)
    reference = load_reference(reference_source, split_madd=board == "simavr")   # the AVR
    params = dict(reference.DEFAULT_PARAMS)
    vectors = np.vstack([edge_vectors(params), random_vectors(count, seed, params)])
    torques, status, counts = run(folder, vectors, work / "run")
    want_t, want_s = run_reference(reference, vectors)
    bad = agree(torques, status, want_t, want_s)
    return vectors, bad, (torques, status, counts), (want_t, want_s)


def build_simavr(folder, make="make"):
    """Build twsb_simavr.elf (avr-gcc) and its runner twsb_simavr_run (host cc, libsimavr) in a
    folder written by emit-c --board simavr."""
    run_command([make, "-s", "-C", str(folder)])
    return Path(folder) / "twsb_simavr.elf"


def run_simavr(folder, vectors, work=None, make="make", timeout=600):
    """Run the simavr board's firmware on ``vectors``: torques (N, 2), status (N,), cycles (N,)
    of each twsb_controller_step at the ATmega328P's clock (call overhead subtracted)."""
    folder = Path(folder)
    work = Path(work) if work is not None else folder / "run"
    work.mkdir(parents=True, exist_ok=True)
    write_vectors(work / "vectors.txt", vectors)
    build_simavr(folder, make)
    proc = run_command([make, "-s", "-C", str(folder), "run", f"VECTORS_DIR={work.resolve()}"],
                       timeout=timeout)
    rows = [line.split() for line in proc.stdout.splitlines() if line.strip()]
    if len(rows) != len(vectors):
        raise TwsbError(f"simavr printed {len(rows)} results for {len(vectors)} vectors:\n"
                        f"{proc.stderr}")
    # The torques come as the hex digits of their float32 bits: exact, -0 included.
    bits = np.array([[int(r[0], 16), int(r[1], 16)] for r in rows], dtype=np.uint32)
    torques = bits.view(np.float32).astype(float)
    status = np.array([int(r[2]) for r in rows], dtype=np.int64)
    cycles = np.array([int(r[3]) for r in rows], dtype=np.int64)
    return torques, status, cycles


def assert_fault_latch(run, fault, bits, period=None, control_period=0.01):
    """The checks of a row of the PIL fault tables (tests/test_safety.py on the stm32f4,
    tests/test_arduino_pil.py in simavr), on a pil.PilRun with one injected sil.Fault: the
    firmware's commands equal the references' on its own samples; with no ``bits``, nothing
    latches and the body stays up; else the first latched sample holds exactly ``bits``, the
    latch stays, it comes ``period`` periods from the fault's first sample (None: the caller
    checks when), and both commands are 0 from then on. Returns the first latched index, or
    None. How PIL's safe bits compare with SIL's is the caller's (the AVR's run may be a
    period longer)."""
    from twsbgen import pil
    r = run.pil
    assert run.max_command_difference <= pil.COMMAND_TOLERANCE
    latched = np.nonzero(r.safe)[0]
    if not bits:
        assert len(latched) == 0 and abs(r.pitch).max() < 0.8
        return None
    first = int(latched[0])
    assert r.safe[first] == bits and np.all(r.safe[first:] != 0)
    if period is not None:
        assert first - int(round(fault.start / control_period)) + 1 == period
    assert np.all(r.torque_left[first:] == 0) and np.all(r.torque_right[first:] == 0)
    return first


def tool(name):
    """Path of an external tool, or a TwsbError naming the Debian package that has it."""
    path = shutil.which(name)
    if path is None:
        raise TwsbError(f"{name} is not installed (see .ci/run for the packages)")
    return path


# -- input vectors ------------------------------------------------------------------------

def random_vectors(count, seed, params, reset_probability=0.3, fall_probability=0.01):
    """``count`` random vectors around the operating region of ``params`` (name -> value).

    Errors land inside and outside the ANPD bands (log-uniform magnitudes from 1e-4 to a few
    times the band), the pitch reference and the torques saturate sometimes, a few pitches
    are past fall_limit (then FALLEN holds until the next reset). Values are float32.
    """
    rng = np.random.default_rng(seed)
    radius = float(params.get("R", 0.05))
    fall = float(params["fall_limit"])

    def signed(scale, n):
        magnitude = scale * 10.0 ** rng.uniform(-4, 0.5, n)
        return np.where(rng.random(n) < 0.5, -1.0, 1.0) * magnitude
    n = count
    x = signed(0.5, n)                      # robot position, m
    xr = x + signed(0.3, n)                 # position error across the band
    v, vr = signed(0.5, n), signed(0.5, n)
    split = rng.uniform(-1, 1, n)
    phi_sum = 2 * x / radius
    phi_dot_sum = 2 * v / radius
    pitch = signed(0.3, n)
    tilted = rng.random(n) < fall_probability
    pitch[tilted] = np.where(rng.random(tilted.sum()) < 0.5, -1, 1) * rng.uniform(fall, 1.5 * fall,
                                                                                   tilted.sum())
    rows = np.column_stack([
        (rng.random(n) < reset_probability).astype(float),
        phi_sum / 2 + split, phi_sum / 2 - split,
        phi_dot_sum / 2 + 3 * split, phi_dot_sum / 2 - 3 * split,
        pitch, signed(2.0, n), xr, vr, signed(2.0, n)])
    zero = rng.random((n, 9)) < 0.02                 # exact zeros now and then
    rows[:, 1:][zero] = 0.0
    return _float32(rows)


def edge_vectors(params):
    """Edge cases: errors exactly at and next to delta, zero, +-1e30, NaN, +-Inf in every
    field, pitch at and past the fall limit (latched, then with a NaN, then reset)."""
    f = np.float32
    d1, d2, fall = f(params.get("delta1", 0.1)), f(params.get("delta2", 0.1)), f(params["fall_limit"])
    sa = f(params.get("angle_scale", 1.0))
    sx = f(params.get("position_scale", 1.0))
    up, down = (lambda v: np.nextafter(f(v), f(np.inf))), (lambda v: np.nextafter(f(v), f(-np.inf)))
    rows = []

    def row(reset=1, **fields):
        values = dict.fromkeys(MEASUREMENT + REFERENCE, 0.0)
        values.update(fields)
        rows.append([reset] + [values[k] for k in MEASUREMENT + REFERENCE])
    row()                                           # rest
    for k in (1, -1):
        for e in (d1 / sx, up(d1 / sx), down(d1 / sx)):
            row(position=k * e)                     # e1 at delta1
        for e in (d2 / sx, up(d2 / sx), down(d2 / sx)):
            row(velocity=k * e)                     # e1' at delta2
        for e in (d1 / sa, up(d1 / sa), down(d1 / sa)):
            row(pitch=k * e)                        # e2 at delta1
        for e in (d2 / sa, up(d2 / sa), down(d2 / sa)):
            row(pitch_rate=k * e)                   # e2' at delta2
    for name in MEASUREMENT + REFERENCE:
        for value in (1e30, -1e30, np.nan, np.inf, -np.inf, 1e-45, -0.0, 3.4e38):
            row(**{name: value})
    row(pitch=fall)                                 # at the limit: not fallen
    row(pitch=-fall)
    row(pitch=up(fall))                             # past it: FALLEN, latched
    row(reset=0)                                    # still FALLEN at rest
    row(reset=0, pitch_rate=np.nan)                 # INVALID_INPUT | FALLEN
    row(reset=0, pitch=0.01)                        # still FALLEN
    row(pitch=0.01)                                 # reset: runs again
    row(pitch=-up(fall))
    row(reset=0)
    row(position=1e30, velocity=-1e30)              # pitch reference clamps
    row(phi_left=1e30, phi_right=1e30)              # x overflows to inf -> INVALID_INPUT
    row(acceleration=1e30)                          # compensation overflows
    row(acceleration=3e37, pitch_rate=3e37)
    return _float32(np.array(rows, dtype=np.float64))


def _float32(rows):
    rows = np.asarray(rows, dtype=np.float64)
    with np.errstate(over="ignore"):
        rows[:, 1:] = rows[:, 1:].astype(np.float32).astype(np.float64)
    return rows


def agree(a_torques, a_status, b_torques, b_status, tolerance=1e-5):
    """Indices where two runs disagree: |difference| > tolerance (1 + |torque|) or status differs."""
    bad = np.abs(a_torques - b_torques) > tolerance * (1 + np.abs(b_torques))
    return np.nonzero(bad.any(axis=1) | (a_status != b_status))[0]


# -- software in the loop -----------------------------------------------------------------

def closed_loop(host: HostController, loop, scenario):
    """The host-compiled controller driving the CasADi plant of ``loop`` (a ClosedLoop) through
    ``scenario``, as ClosedLoop.simulate does: the same reference, disturbance (loop.inputs),
    substeps of NumericModel.rk4 with the command held, noise added to the measurement.

    Returns a dict of arrays sampled at the period start: t, x (m), pitch (rad),
    torque_left, torque_right, status.
    """
    if getattr(loop, "measurement_delay", 0) or getattr(loop, "actuation_delay", 0):
        raise TwsbError("closed_loop: measurement and actuation delays are not modelled here")
    t, ref, xi, noise = loop.inputs(scenario)
    nm = loop.numeric
    n, k = nm.n, nm.k
    p = nm.p0
    il, ir, ia = loop.slots
    read = list(loop.structure.measurement_indices)
    U = loop.structure.input_map      # the robot's inputs from the two wheel commands
    spec = loop.model.spec
    radius = spec.wheel_radius_in(p)
    rk4 = nm.rk4
    state = np.asarray(loop.initial_carry(scenario)[:2 * n], dtype=float)
    out = {key: np.zeros(len(t)) for key in ("x", "pitch", "torque_left", "torque_right")}
    out["status"] = np.zeros(len(t), dtype=np.int64)
    host.init()
    for i in range(len(t)):
        measured = state[read] + noise[:, i]
        left, right, status = host.step(measured, ref[:, i])
        out["x"][i] = radius * (state[il] + state[ir]) / 2
        out["pitch"][i] = state[ia]
        out["torque_left"][i], out["torque_right"][i], out["status"][i] = left, right, status
        u = np.array([left, right]) if U.shape[0] == 2 else U @ np.array([left, right])
        for s in range(loop.substeps):
            state = np.asarray(rk4(state, u, xi[s * k:(s + 1) * k, i], p, loop.dt)).ravel()
    out["t"] = t
    return out



# -- twsb_powf alone ----------------------------------------------------------------------

def c_float_literal(value) -> str:
    """A float32 value as a C literal, NaN, the infinities and -0 included (test mains)."""
    if np.isnan(value):
        return "NAN"
    if np.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return "-0.0F" if value == 0 and np.signbit(value) else f"{float(value)!r}F"


def _power_printer():
    import sympy as sp
    from twsbgen.codegen.printers import Float32CPrinter
    return Float32CPrinter({sp.Symbol("x", real=True): "x"})


def _power(exponent: str):
    import sympy as sp
    x = sp.Symbol("x", real=True)
    return x ** (sp.Float(exponent) if "." in exponent else sp.Rational(exponent))


def printed_power(exponent: str) -> str:
    """The C the controller prints for x**exponent ("1/10" exact, "0.123" a float)."""
    return _power_printer().expression(_power(exponent))


def fast_pow_source_for(exponents, tables=True) -> str:
    """C source: twsb_powf and twsb_test_power(which, x), the printed x**exponents[which]; with
    tables (as the step's exponents have) or without (init's: twsb_powf's general path)."""
    from twsbgen.codegen.render import fast_pow_source
    printer = _power_printer()
    cases = "\n".join(f"    case {i}: return {printer.expression(_power(e))};"
                      for i, e in enumerate(exponents))
    return f"""#include <math.h>
#include <stdint.h>
{fast_pow_source(sorted(printer.powers_used) if tables else ())}
float twsb_test_power(int which, float x)
{{
    switch (which) {{
{cases}
    default: return 0.0F;
    }}
}}
void twsb_test_sweep(int which, const float *x, float *out, long count)
{{
    for (long i = 0; i < count; i++) {{
        out[i] = twsb_test_power(which, x[i]);
    }}
}}
"""


def fast_pow_library(folder, exponents, cc="gcc", tables=True):
    """Build fast_pow_source_for(exponents, tables) on the host; returns run(which, x) -> float32
    array."""
    folder = Path(folder)
    (folder / "sweep.c").write_text(fast_pow_source_for(exponents, tables))
    run_command([cc, *HOST_CFLAGS, "-shared", str(folder / "sweep.c"), "-lm", "-o",
          str(folder / "libsweep.so")])
    lib = ctypes.CDLL(str(folder / "libsweep.so"))
    lib.twsb_test_sweep.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
    lib.twsb_test_sweep.restype = None

    def run(which, x):
        x = np.ascontiguousarray(x, dtype=np.float32)
        out = np.empty_like(x)
        lib.twsb_test_sweep(which, x.ctypes.data, out.ctypes.data, len(x))
        return out
    return run


# -- twsb_sincosf alone -------------------------------------------------------------------

def ulps(got, exact):
    """|got - exact| in units of the float32 spacing at |exact| (float64 arrays)."""
    spacing = np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
    return np.abs(got.astype(np.float64) - exact) / spacing


def fast_sincos_library(folder, cc="gcc", extra_flags=()):
    """twsb_sinf and twsb_cosf (the emitted C's) built on the host (with ``extra_flags``:
    SPLIT_MADD_FLAGS for the AVR's arithmetic); returns run(x) -> (sin, cos) float32 arrays."""
    from twsbgen.codegen.render import fast_sincos_source
    folder = Path(folder)
    (folder / "sincos.c").write_text(f"""#include <math.h>
#include <stdint.h>
{fast_sincos_source()}
void twsb_test_sincos(const float *x, float *sin_x, float *cos_x, long count)
{{
    for (long i = 0; i < count; i++) {{
        sin_x[i] = twsb_sinf(x[i]);
        cos_x[i] = twsb_cosf(x[i]);
    }}
}}
""")
    run_command([cc, *HOST_CFLAGS, *extra_flags, "-shared", str(folder / "sincos.c"), "-lm",
                 "-o", str(folder / "libsincos.so")])
    lib = ctypes.CDLL(str(folder / "libsincos.so"))
    lib.twsb_test_sincos.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long]
    lib.twsb_test_sincos.restype = None

    def run(x):
        x = np.ascontiguousarray(x, dtype=np.float32)
        sin_x, cos_x = np.empty_like(x), np.empty_like(x)
        lib.twsb_test_sincos(x.ctypes.data, sin_x.ctypes.data, cos_x.ctypes.data, len(x))
        return sin_x, cos_x
    return run


def fast_atan2_library(folder, cc="gcc", extra_flags=()):
    """twsb_atan2f (the firmware's) built on the host (with ``extra_flags``: SPLIT_MADD_FLAGS
    for the AVR's arithmetic); returns run(y, x) -> atan2 as a float32 array."""
    from twsbgen.codegen.render import fast_atan2_source
    folder = Path(folder)
    (folder / "atan2.c").write_text(f"""#include <math.h>
#include <stdint.h>
{fast_atan2_source()}
void twsb_test_atan2(const float *y, const float *x, float *angle, long count)
{{
    for (long i = 0; i < count; i++) {{
        angle[i] = twsb_atan2f(y[i], x[i]);
    }}
}}
""")
    run_command([cc, *HOST_CFLAGS, *extra_flags, "-shared", str(folder / "atan2.c"), "-lm",
                 "-o", str(folder / "libatan2.so")])
    lib = ctypes.CDLL(str(folder / "libatan2.so"))
    lib.twsb_test_atan2.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long]
    lib.twsb_test_atan2.restype = None

    def run(y, x):
        y, x = np.broadcast_arrays(np.asarray(y, dtype=np.float32), np.asarray(x, dtype=np.float32))
        y, x = np.ascontiguousarray(y), np.ascontiguousarray(x)
        angle = np.empty_like(y)
        lib.twsb_test_atan2(y.ctypes.data, x.ctypes.data, angle.ctypes.data, y.size)
        return angle
    return run


class Sensors(ctypes.Structure):
    """twsb_sensors_t (twsb_estimator.h) for ctypes."""
    _fields_ = [(n, ctypes.c_float) for n in ("accel_forward", "accel_up", "gyro_pitch",
                                             "phi_left", "phi_right")]


class Measurement(ctypes.Structure):
    """twsb_measurement_t (twsb_controller.h) for ctypes."""
    _fields_ = [(n, ctypes.c_float) for n in ("phi_left", "phi_right", "phi_left_dot",
                                             "phi_right_dot", "pitch", "pitch_rate")]


# -- issue 26 item 1: the balance matrix --------------------------------------------------------

# A row: (case, pulse, faults) on the default board for 30 s. "noise" is in every row (the
# sensor model's); the gyro's 5 deg/s bias and the accelerometer's 50 mg forward offset from
# power-on.
BALANCE_ROWS = {"case 1": ("1", "printed", ()),
                "case 2, gravity_23deg": ("2", "gravity_23deg", ()),
                "5 deg/s gyro bias": ("1", "printed", ("gyro-bias=0.0873@0",)),
                "50 mg accelerometer offset": ("1", "printed", ("accel-bias=0.4903@0",))}
BALANCE_PP = 0.01      # rad: the pitch's peak to peak over the last 3 s, at most
# the committed gain files of each robot the matrix runs (example file stems)
BALANCE_GAINS = {"paper_sim": ("tuned_pd", "tuned_npd", "tuned_anpd", "anpd_gains"),
                 "experiment": ("experiment_gains", "tuned_experiment")}


def balance_row(robot, gains, row, duration=30.0, work=None):
    """PIL (the emulated firmware, QEMU) and SIL of one matrix row: robot and gains are example
    file stems, row a BALANCE_ROWS key, on the stm32f4 default board. Returns the PilRun and,
    for "pil" and "sil", the verdict, the pitch's peak to peak over the last 3 s (rad), the
    largest |x_ref - x| there (m), the largest |pitch| once let go (rad) and the safe bits.
    ``work``: run_pil's (a folder kept for the rows of one firmware builds it once)."""
    from twsbgen import boards, pil, sil
    from twsbgen.model import derive
    from twsbgen.spec import load_controller, load_robot
    examples = Path(__file__).resolve().parents[1] / "examples"
    case, pulse, faults = BALANCE_ROWS[row]
    run = pil.run_pil(derive(load_robot(examples / f"{robot}.toml")),
                      load_controller(examples / f"{gains}.toml"),
                      boards.get("stm32f4").default_description(), case=case, duration=duration,
                      pulse=pulse, faults=[sil.parse_fault(f) for f in faults], work=work)
    figures = {}
    for name, r in (("pil", run.pil), ("sil", run.sil)):
        tail, up = r.t > r.t[-1] - 3.0, r.t >= (r.release or 0.0)
        figures[name] = {"verdict": sil.verdict(r), "pp": float(np.ptp(r.pitch[tail])),
                         "position": float(np.abs(r.x_ref[tail] - r.x[tail]).max()),
                         "largest_pitch": float(np.abs(r.pitch[up]).max()),
                         "safe": int(r.metrics["safe"]), "fallen": bool(r.metrics["fallen"])}
    return run, figures
