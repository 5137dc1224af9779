"""Scenarios as data: the paper's cases as built-in presets, and scenario files (TOML).

A scenario file gives the horizon, the reference profile, a disturbance (channel, shape,
amplitude, time, width), the initial pitch and measurement noise (alone or with the
disturbance); :func:`load_scenario` turns it into a :class:`twsbgen.simulate.Scenario` and
refuses a bad one with a SpecError naming the file and the key; :func:`scenario_from_text` does
the same for a file's text kept elsewhere (a robustness campaign's manifest).
docs/scenarios.md documents the format.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

from .errors import SpecError, TwsbError
from .simulate import CASES, PULSES, SHAPES, Scenario
from .simulate.scenario import ScenarioValueError
from .spec import free_text, number, parse_toml, read_toml, table
from .text import MAX_DESCRIPTION

__all__ = ["PRESETS", "load_scenario", "read_scenario", "scenario_from_text", "preset"]

# The paper's cases: 1 (no external force), 2 (the pitch pulse of ERRATA 6), noise.
PRESETS = {case: Scenario(case=case) for case in CASES}

REFERENCE_KEYS = {"kind": "reference", "distance": "distance", "v_max": "v_max",
                  "a_max": "a_max", "j_max": "j_max", "start": "start"}
DISTURBANCE_KEYS = ("channel", "shape", "amplitude", "centre", "time", "width", "angle")
NOISE_KEYS = {"pitch": "noise_pitch", "wheel": "noise_wheel", "seed": "seed"}
INITIAL_KEYS = {"pitch": "initial_tilt"}
TOP_KEYS = ("description", "duration", "reference", "disturbance", "initial", "noise")
# a Scenario field -> the file's key that sets it (for errors)
FILE_KEYS = {"duration": "duration",
             **{f: f"reference.{k}" for k, f in REFERENCE_KEYS.items()},
             **{f: f"initial.{k}" for k, f in INITIAL_KEYS.items()},
             **{f: f"noise.{k}" for k, f in NOISE_KEYS.items()},
             "pulse_centre": "disturbance.centre", "pulse_width": "disturbance.width",
             "pulse_angle": "disturbance.angle", "pulse_amplitude": "disturbance.amplitude"}


def preset(case: str, **changes) -> Scenario:
    """A copy of the preset of ``case`` with ``changes``."""
    return dataclasses.replace(PRESETS[case], **changes)


def _keys(section, allowed, path, prefix):
    for key in section:
        if key not in allowed:
            raise SpecError(path, f"{prefix}{key}", f"unknown key ({', '.join(allowed)})")


def load_scenario(path, spec=None) -> Scenario:
    """The Scenario of the file at ``path``; with a RobotSpec ``spec`` the disturbance channel
    is checked against the robot's disturbances. SpecError(path, key) on any problem."""
    path = Path(path)
    data, _ = read_toml(path)
    return _scenario(data, path, spec)


def read_scenario(path, spec=None):
    """(text, sha256, Scenario) of the scenario file at ``path``: what a robustness campaign
    keeps in its manifest, so a resume does not depend on the file. SpecError as load_scenario."""
    path = Path(path)
    _, digest = read_toml(path)     # the checks and one-line errors of every input file
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != digest:
        raise SpecError(path, None, "the file changed while it was read")
    text = data.decode("utf-8")
    return text, digest, scenario_from_text(text, path, spec)


def scenario_from_text(text: str, path, spec=None) -> Scenario:
    """The Scenario of a scenario file's ``text``, errors naming ``path`` (where it came from)."""
    return _scenario(parse_toml(text, path), Path(path), spec)


def _scenario(data, path, spec):
    _keys(data, TOP_KEYS, path, "")
    free_text(data.get("description", ""), path, "description", MAX_DESCRIPTION)
    values = {}
    if "duration" in data:
        values["duration"] = number(data["duration"], path, "duration")
        if values["duration"] <= 0:
            raise SpecError(path, "duration", f"must be a positive number of seconds, got {values['duration']:g}")

    ref = table(data, "reference", path, required=False)
    _keys(ref, tuple(REFERENCE_KEYS), path, "reference.")
    for key, field in REFERENCE_KEYS.items():
        if key in ref:
            if key == "kind":
                if ref[key] not in ("profile", "step", "none"):
                    raise SpecError(path, "reference.kind", f"unknown reference '{ref[key]}' (profile, step, none)")
                values[field] = ref[key]
            else:
                values[field] = number(ref[key], path, f"reference.{key}")
                if key in ("v_max", "a_max", "j_max") and values[field] <= 0:
                    raise SpecError(path, f"reference.{key}", f"must be positive, got {values[field]:g}")

    dist = table(data, "disturbance", path, required=False)
    _keys(dist, DISTURBANCE_KEYS, path, "disturbance.")
    noise = table(data, "noise", path, required=False)
    _keys(noise, tuple(NOISE_KEYS), path, "noise.")
    shape = dist.get("shape", "gaussian" if dist else "none")
    if shape not in SHAPES + ("none",):
        raise SpecError(path, "disturbance.shape", f"unknown shape '{shape}' (gaussian, step, none)")
    if shape != "none":
        values["case"] = "2"
        if noise:   # the push and the sensor noise at once
            values["with_noise"] = True
        values["disturbance_shape"] = shape
        if "centre" in dist and "time" in dist:
            raise SpecError(path, "disturbance.time", "give centre or time, not both")
        for key, field in (("centre", "pulse_centre"), ("time", "pulse_centre"),
                           ("width", "pulse_width"), ("angle", "pulse_angle")):
            if key in dist:
                values[field] = number(dist[key], path, f"disturbance.{key}")
        if "width" in dist and values["pulse_width"] <= 0:
            raise SpecError(path, "disturbance.width", f"must be positive, got {values['pulse_width']:g}")
        amplitude = dist.get("amplitude", "printed")
        if isinstance(amplitude, str):
            if amplitude not in PULSES:
                raise SpecError(path, "disturbance.amplitude", f"'{amplitude}' is neither a number "
                                f"(the channel's unit) nor a named reading ({', '.join(PULSES)})")
            values["pulse"] = amplitude
        else:
            values["pulse_amplitude"] = number(amplitude, path, "disturbance.amplitude")
        if "channel" in dist:
            channel = dist["channel"]
            names = [d.name for d in spec.disturbances] if spec is not None else None
            if not isinstance(channel, str) or (names is not None and channel not in names):
                raise SpecError(path, "disturbance.channel", f"'{channel}' is not a disturbance of "
                                f"the robot ({', '.join(names) if names else 'it has none'})")
            values["disturbance_channel"] = channel
    elif noise:
        values["case"] = "noise"
    for key, field in NOISE_KEYS.items():
        if key in noise:
            value = noise[key]
            if key == "seed":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise SpecError(path, "noise.seed", f"expected a whole number >= 0, got {value!r}")
                values[field] = value
            else:
                values[field] = number(value, path, f"noise.{key}")
                if values[field] < 0:
                    raise SpecError(path, f"noise.{key}", f"must be >= 0, got {values[field]:g}")

    initial = table(data, "initial", path, required=False)
    _keys(initial, tuple(INITIAL_KEYS), path, "initial.")
    for key, field in INITIAL_KEYS.items():
        if key in initial:
            values[field] = number(initial[key], path, f"initial.{key}")
    scenario = Scenario(**values)
    try:
        return scenario.validate()
    except ScenarioValueError as exc:       # the file's key of the field that is out of range
        raise SpecError(path, FILE_KEYS.get(exc.field), str(exc)) from None
    except TwsbError as exc:
        raise SpecError(path, None, str(exc)) from None
