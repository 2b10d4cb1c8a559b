"""Reading parameter files: YAML with a unit and a source beside every number.

Every error is an `InputError` whose one-line message names the field and the value.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from models.errors import InputError

# unit spelled in a file -> factor to SI, per physical quantity
UNITS: dict[str, dict[str, float]] = {
    "mass": {"kg": 1.0, "g": 1e-3},
    "length": {"m": 1.0, "mm": 1e-3},
    "inertia": {"kg m^2": 1.0, "kg mm^2": 1e-6},
    "angle": {"rad": 1.0, "deg": np.pi / 180.0, "mrad": 1e-3},
    "stiffness": {"N m/rad": 1.0},
    "damping": {"N m s/rad": 1.0},
    "speed": {"m/s": 1.0, "mm/s": 1e-3},
    "acceleration": {"m/s^2": 1.0},
    "compliance": {"m/N": 1.0, "mm/N": 1e-3, "um/N": 1e-6},
    "ratio": {"1": 1.0, "%": 1e-2},
}


@dataclass(frozen=True)
class Uncertain:
    """One uncertain number of a task or robot file: its nominal value and range in SI (as
    the field holds it), and where the range comes from."""

    field: str            # the dotted field: "hole.clearance_m", "robot.joints.k[0]"
    nominal: float
    lo: float
    hi: float
    source: str


# libyaml's safe loader where PyYAML was built with it: the same documents, 5-10x faster to
# read (a sweep reads the task and robot files at every point)
SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(path: str | Path, what: str) -> dict[str, Any]:
    """The mapping in a YAML file, or an InputError that says why it is not one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what}: file {str(path)!r} does not exist")
    try:
        data = yaml.load(path.read_text(), Loader=SAFE_LOADER)
    except UnicodeDecodeError:
        raise InputError(f"{what}: {path} is not a text file") from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise InputError(f"{what}: {path} is not valid YAML{where}") from None
    if not isinstance(data, Mapping):
        raise InputError(f"{what}: {path} must hold a mapping, not {type(data).__name__}")
    return dict(data)


def check_keys(data: Mapping[str, Any], required: set[str], optional: set[str], where: str) -> None:
    """Refuse unknown and missing fields."""
    unknown = sorted(set(data) - required - optional, key=str)   # YAML keys need not be text
    if unknown:
        raise InputError(f"{where}.{unknown[0]}: unknown field (expected one of "
                         f"{', '.join(sorted(required | optional))})")
    missing = sorted(required - set(data))
    if missing:
        raise InputError(f"{where}.{missing[0]}: missing field")


def number(value: Any, field: str) -> float:
    """A finite real number (bool is not one)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{field}: expected a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:            # an integer of hundreds of digits (str() may refuse it)
        digits = int(value.bit_length() * 0.30103) + 1
        raise InputError(f"{field}: expected a finite number, got an integer of about {digits} "
                         "digits") from None
    if not np.isfinite(v):
        raise InputError(f"{field}: expected a finite number, got {value!r}")
    return v


def quantity(entry: Any, kind: str, field: str, size: int | None = None) -> float | np.ndarray:
    """A `{value, unit, source}` entry converted to SI; `size` asks for a list of that length.
    A `range: [lo, hi]` beside the value (in the same unit) is read by `quantity_range`."""
    if not isinstance(entry, Mapping):
        raise InputError(f"{field}: expected {{value, unit, source}}, got {entry!r}")
    check_keys(entry, {"value", "unit", "source"}, {"note", "range"}, field)
    unit = entry["unit"]
    factors = UNITS[kind]
    if not isinstance(unit, str) or unit not in factors:
        raise InputError(f"{field}.unit: {unit!r} is not a unit of {kind} "
                         f"(use one of {', '.join(factors)})")
    if not isinstance(entry["source"], str) or not entry["source"].strip():
        raise InputError(f"{field}.source: expected a text saying where the value comes from")
    value = entry["value"]
    if size is None:
        return number(value, f"{field}.value") * factors[unit]
    if not isinstance(value, list) or len(value) != size:
        raise InputError(f"{field}.value: expected a list of {size} numbers, got {value!r}")
    return np.array([number(v, f"{field}.value[{i}]") for i, v in enumerate(value)]) * factors[unit]


def positive(value: float, field: str, shown: float | None = None, unit: str = "") -> float:
    """Refuse zero and negative values of quantities that must be positive."""
    if value <= 0.0:
        raise InputError(f"{field}: must be positive, got {shown if shown is not None else value:g}"
                         f"{' ' + unit if unit else ''}")
    return value


def quantity_range(entry: Mapping, kind: str, field: str, size: int | None = None
                   ) -> list[Uncertain]:
    """The uncertain numbers of a `{value, unit, source, range: [lo, hi]}` entry (lo and hi
    numbers, or lists of `size` for a list value), in SI, each named `field` (or
    `field[i]`), checked lo ≤ value ≤ hi; [] where there is no range or its ends coincide."""
    if "range" not in entry:
        return []
    value = quantity(entry, kind, field, size)
    span = entry["range"]
    if not isinstance(span, list) or len(span) != 2:
        raise InputError(f"{field}.range: expected [lo, hi], got {span!r}")
    factor = UNITS[kind][entry["unit"]]
    ends = []
    for end in span:
        if size is None:
            ends.append(np.array([number(end, f"{field}.range")]) * factor)
        elif not isinstance(end, list) or len(end) != size:
            raise InputError(f"{field}.range: expected two lists of {size} numbers, got {span!r}")
        else:
            ends.append(np.array([number(v, f"{field}.range") for v in end]) * factor)
    values = np.atleast_1d(value)
    out = []
    for i, (v, lo, hi) in enumerate(zip(values, *ends)):
        name = field if size is None else f"{field}[{i}]"
        if not lo <= v <= hi:
            raise InputError(f"{name}.range: [{lo / factor:g}, {hi / factor:g}] must hold the "
                             f"value {v / factor:g} (lo <= value <= hi)")
        if hi > lo:
            out.append(Uncertain(name, float(v), float(lo), float(hi), str(entry["source"])))
    return out
