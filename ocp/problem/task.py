"""The task file: chamfer, peg, misalignments, allowable loads and the case table (SPEC §2–3)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from models.contact import ContactLaw, LoadLimits
from models.errors import InputError
from models.parameters import Uncertain, check_keys, number, read_yaml

DEFAULT_TASK = Path(__file__).with_name("default_task.yaml")
LOAD_MODES = ("contact", "lateral")
# Upper limits that catch a value written in mm where the field is in m (MODEL.md §9, 37)
MAX_PEG_WIDTH_M = 1.0
MAX_APPROACH_M = 1.0
MAX_INSERTION_DEPTH_M = 1.0
# k_c, N/m: steel parts with a compliant gripper lie in 1e6-1e8; outside this range the
# exact simulation's steps shrink or grow past use (and N/mm for N/m is a factor 1e3)
STIFFNESS_RANGE = (1.0e3, 1.0e10)
# The numbers of the parts and their contact that may be uncertain: written
# `{value: v, range: [lo, hi], source: ...}` instead of a number. The misalignment is a range
# already (the box ±d, ±dθ); the allowable loads are requirements; the rest is the cell's
# layout, known.
UNCERTAIN = ("chamfer_deg", "peg_width_m", "loads.mu", "contact.stiffness_N_m",
             "contact.damping_s_m", "hole.clearance_m")


def is_range(entry: Any) -> bool:
    """A field written as {value, range, source}."""
    return isinstance(entry, dict) and "value" in entry and "range" in entry


def range_entry(entry: Any, field: str) -> tuple[float, float, float, str]:
    """(value, lo, hi, source) of a {value, range: [lo, hi], source} entry, checked:
    lo ≤ value ≤ hi, a source given. One-line InputErrors naming the field."""
    check_keys(entry, {"value", "range", "source"}, set(), field)
    value = number(entry["value"], f"{field}.value")
    span = entry["range"]
    if not isinstance(span, (list, tuple)) or len(span) != 2:
        raise InputError(f"{field}.range: expected [lo, hi], got {span!r}")
    lo, hi = (number(v, f"{field}.range") for v in span)
    if not lo <= value <= hi:
        raise InputError(f"{field}.range: [{lo:g}, {hi:g}] must hold the value {value:g} "
                         f"(lo <= value <= hi)")
    source = entry["source"]
    if not isinstance(source, str) or not source.strip():
        raise InputError(f"{field}.source: expected a text saying where the range comes from "
                         "(or 'assumed')")
    return value, lo, hi, source


def split_ranges(raw: dict) -> tuple[dict, list[Uncertain]]:
    """The task mapping with every range entry replaced by its value, and the ranges (those
    whose ends differ). A range on a field that may not carry one is refused."""
    values = copy.deepcopy(raw)
    found: list[Uncertain] = []

    def walk(node: dict, prefix: str) -> None:
        for key, entry in node.items():
            field = f"{prefix}{key}"
            if is_range(entry):
                if field not in UNCERTAIN:
                    raise InputError(f"task.{field}: may not carry a range (uncertain fields: "
                                     f"{', '.join(UNCERTAIN)})")
                value, lo, hi, source = range_entry(entry, f"task.{field}")
                node[key] = value
                if hi > lo:
                    found.append(Uncertain(field, value, lo, hi, source))
            elif isinstance(entry, dict) and key != "cases":
                walk(entry, f"{field}.")

    walk(values, "")
    return values, found


@dataclass(frozen=True)
class CaseSpec:
    """One row of the case table: misalignment as multiples of (d, d, dθ)."""

    name: str
    label: str
    dx: float | str
    dy: float | str
    dtheta: float


@dataclass(frozen=True)
class Workspace:
    """The region where the fixture may go: the hole's place and the hand angle, each an
    interval (lo = hi fixes it), and the elbow configurations allowed."""

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    phi_deg: tuple[float, float]
    elbows: tuple[int, ...]      # +1: θ2 > 0 (the paper's), -1: θ2 < 0


@dataclass(frozen=True)
class Task:
    chamfer: float          # α, rad
    peg_width: float        # b, m
    d: float                # m
    rho: float
    dtheta: float           # rad
    load_mode: str
    normal_max: float       # N
    mu: float
    Fx: float               # N (lateral mode)
    Fy: float
    tau_z: float            # N m
    cases: tuple[CaseSpec, ...]
    signs: str
    z_axis_limits: bool
    contact_stiffness: float   # k_c, N/m, of the compliant contact (models/contact.py)
    contact_damping: float     # c_c, s/m (Hunt–Crossley)
    approach_height: float     # m above first contact where the approach starts (assumed)
    clearance: float           # c: the hole's per-side radial clearance, m
    insertion_depth: float     # L: how far below the chamfer's lower edge the insertion ends, m
    rigid_clearance: bool      # the rigid plan (Eq. 4) counts the clearance too
    workspace: Workspace       # where the fixture may go (studies.placement)
    raw: dict               # every input as used, defaults filled in (for summary.yaml)
    ranges: tuple[Uncertain, ...] = ()   # the uncertain numbers, each with its range

    @property
    def tan_alpha(self) -> float:
        return float(np.tan(self.chamfer))

    def allowable_lateral(self) -> tuple[float, float, float]:
        """Allowable (Fx, Fy, τz) in {H} (SPEC §2): given, or from the face's normal-force limit."""
        if self.load_mode == "lateral":
            return self.Fx, self.Fy, self.tau_z
        a = self.chamfer
        lateral = self.normal_max * (np.sin(a) - self.mu * np.cos(a))
        return lateral, lateral, self.tau_z

    def vertical_reaction(self) -> float:
        """The insertion axis's reaction at the normal-force limit, N (contact mode)."""
        a = self.chamfer
        return self.normal_max * (np.cos(a) + self.mu * np.sin(a))


def _merge(base: dict, override: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if key not in base:
            raise InputError(f"{where}{key}: unknown field (expected one of {', '.join(base)})")
        if key == "cases" or is_range(base[key]) or is_range(value):
            out[key] = value    # a user's table, or a range entry, replaces the default's
        elif isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise InputError(f"{where}{key}: expected a mapping, got {value!r}")
            out[key] = _merge(base[key], value, f"{where}{key}.")
        else:
            out[key] = value
    return out


def load_task(path: str | Path | None = None, **overrides: Any) -> Task:
    """Read a task file over the defaults; `overrides` (e.g. chamfer_deg=30) win over both."""
    raw = read_yaml(DEFAULT_TASK, "task")
    if path is not None:
        raw = _merge(raw, read_yaml(path, "task"), "task.")
    for key, value in overrides.items():
        if value is None:
            continue
        *path, field = key.split(".")
        target = raw
        for part in path:
            target = target.get(part) if isinstance(target, dict) else None
        if not isinstance(target, dict) or field not in target:
            raise InputError(f"task.{key}: unknown field")
        target[field] = value
    return parse_task(raw)


def parse_task(raw: dict) -> Task:
    """Check a complete task mapping (its ranges too: each end must make a task as physical
    as the nominal one); every problem is a one-line InputError."""
    values, ranges = split_ranges(raw)
    task = _parse_values(values, raw)
    for u in ranges:
        for end, v in (("low", u.lo), ("high", u.hi)):
            try:
                _parse_values(_with(values, u.field, v), raw)
            except InputError as exc:
                raise InputError(f"task.{u.field}.range: at its {end} end {v:g}: {exc}") from None
    return replace(task, ranges=tuple(ranges))


def _with(values: dict, field: str, value: float) -> dict:
    """A copy of the task's values with one dotted field set."""
    out = copy.deepcopy(values)
    *path, last = field.split(".")
    node = out
    for part in path:
        node = node[part]
    node[last] = value
    return out


def task_at(task: Task, values: dict[str, float]) -> Task:
    """The task with some uncertain fields at other values (dotted names as in UNCERTAIN),
    the rest nominal; its ranges dropped. Unchecked beyond the parse (the range's ends were)."""
    raw = split_ranges(task.raw)[0]
    for field, value in values.items():
        raw = _with(raw, field, float(value))
    return _parse_values(raw, task.raw)


def _parse_values(raw: dict, original: dict) -> Task:
    """`parse_task` of a mapping of plain values; `original` is kept as the task's raw."""
    check_keys(raw, {"chamfer_deg", "peg_width_m", "misalignment", "loads", "cases", "signs",
                     "z_axis_limits", "contact", "approach", "hole", "workspace"}, set(),
               "task")
    chamfer_deg = number(raw["chamfer_deg"], "task.chamfer_deg")
    if not 0.0 < chamfer_deg < 90.0:
        raise InputError(f"task.chamfer_deg: must lie strictly between 0 and 90, got {chamfer_deg:g}")
    b = _at_most(_positive(raw["peg_width_m"], "task.peg_width_m"), MAX_PEG_WIDTH_M,
                 "task.peg_width_m")

    mis = raw["misalignment"]
    check_keys(mis, {"d_m", "rho", "dtheta_rad"}, set(), "task.misalignment")
    d = number(mis["d_m"], "task.misalignment.d_m")
    if d < 0.0:
        raise InputError(f"task.misalignment.d_m: must not be negative, got {d:g}")
    rho = number(mis["rho"], "task.misalignment.rho")
    if not 0.0 <= rho <= 1.0:
        raise InputError(f"task.misalignment.rho: must lie in [0, 1], got {rho:g}")
    dtheta = number(mis["dtheta_rad"], "task.misalignment.dtheta_rad")
    if not 0.0 <= dtheta < np.pi / 4:
        raise InputError(f"task.misalignment.dtheta_rad: must lie in [0, pi/4), got {dtheta:g}")
    if d == 0.0 and dtheta == 0.0:
        raise InputError("task.misalignment: d_m and dtheta_rad are both 0: no misalignment "
                         "to plan for")

    loads = raw["loads"]
    check_keys(loads, {"mode", "normal_max_N", "mu", "Fx_N", "Fy_N", "tau_z_Nm"}, set(),
               "task.loads")
    mode = loads["mode"]
    if mode not in LOAD_MODES:
        raise InputError(f"task.loads.mode: {mode!r} is not one of {', '.join(LOAD_MODES)}")
    normal_max = _positive(loads["normal_max_N"], "task.loads.normal_max_N")
    mu = number(loads["mu"], "task.loads.mu")
    if mu < 0.0:
        raise InputError(f"task.loads.mu: must not be negative, got {mu:g}")
    Fx = _positive(loads["Fx_N"], "task.loads.Fx_N")
    Fy = _positive(loads["Fy_N"], "task.loads.Fy_N")
    tau_z = _positive(loads["tau_z_Nm"], "task.loads.tau_z_Nm")
    alpha = np.radians(chamfer_deg)
    if mode == "contact" and np.tan(alpha) <= mu:
        raise InputError(f"task.loads.mu: {mu:g} >= tan(chamfer_deg = {chamfer_deg:g}) = "
                         f"{np.tan(alpha):.4g}: the peg wedges on the chamfer")

    signs = raw["signs"]
    if signs not in ("paper", "all"):
        raise InputError(f"task.signs: {signs!r} is not one of paper, all")
    if not isinstance(raw["z_axis_limits"], bool):
        raise InputError(f"task.z_axis_limits: expected true or false, got {raw['z_axis_limits']!r}")

    contact = raw["contact"]
    check_keys(contact, {"stiffness_N_m", "damping_s_m"}, set(), "task.contact")
    k_c = _positive(contact["stiffness_N_m"], "task.contact.stiffness_N_m")
    if not STIFFNESS_RANGE[0] <= k_c <= STIFFNESS_RANGE[1]:
        raise InputError(f"task.contact.stiffness_N_m: must lie in [{STIFFNESS_RANGE[0]:g}, "
                         f"{STIFFNESS_RANGE[1]:g}] N/m, got {k_c:g}")
    c_c = number(contact["damping_s_m"], "task.contact.damping_s_m")
    if c_c < 0.0:
        raise InputError(f"task.contact.damping_s_m: must not be negative, got {c_c:g}")
    approach = raw["approach"]
    check_keys(approach, {"height_m"}, set(), "task.approach")
    approach_height = _at_most(_positive(approach["height_m"], "task.approach.height_m"),
                               MAX_APPROACH_M, "task.approach.height_m")
    hole = raw["hole"]
    if not isinstance(hole, dict):
        raise InputError(f"task.hole: expected a mapping, got {hole!r}")
    check_keys(hole, {"clearance_m", "insertion_depth_m", "rigid_clearance"}, set(),
               "task.hole")
    clearance = number(hole["clearance_m"], "task.hole.clearance_m")
    if clearance < 0.0:
        raise InputError(f"task.hole.clearance_m: must not be negative, got {clearance:g}")
    if clearance >= b / 2:
        raise InputError(f"task.hole.clearance_m: {clearance:g} m is not below half the peg "
                         f"width {b / 2:g} m")
    insertion_depth = _at_most(_positive(hole["insertion_depth_m"], "task.hole.insertion_depth_m"),
                               MAX_INSERTION_DEPTH_M, "task.hole.insertion_depth_m")
    if not isinstance(hole["rigid_clearance"], bool):
        raise InputError(f"task.hole.rigid_clearance: expected true or false, got "
                         f"{hole['rigid_clearance']!r}")

    return Task(chamfer=float(alpha), peg_width=b, d=d, rho=rho, dtheta=dtheta, load_mode=mode,
                normal_max=normal_max, mu=mu, Fx=Fx, Fy=Fy, tau_z=tau_z,
                cases=_parse_cases(raw["cases"]), signs=signs,
                z_axis_limits=raw["z_axis_limits"], contact_stiffness=k_c, contact_damping=c_c,
                approach_height=approach_height, clearance=clearance,
                insertion_depth=insertion_depth, rigid_clearance=hole["rigid_clearance"],
                workspace=_parse_workspace(raw["workspace"]),
                raw=copy.deepcopy(original))


def _parse_workspace(raw: Any) -> Workspace:
    if not isinstance(raw, dict):
        raise InputError(f"task.workspace: expected a mapping, got {raw!r}")
    check_keys(raw, {"x_m", "y_m", "phi_deg", "elbow"}, set(), "task.workspace")
    spans = {}
    for key in ("x_m", "y_m", "phi_deg"):
        value, where = raw[key], f"task.workspace.{key}"
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise InputError(f"{where}: expected [lo, hi], got {value!r}")
        lo, hi = (number(v, where) for v in value)
        if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
            raise InputError(f"{where}: expected finite lo <= hi, got [{lo:g}, {hi:g}]")
        spans[key] = (lo, hi)
    if spans["phi_deg"][1] - spans["phi_deg"][0] > 360.0:
        raise InputError(f"task.workspace.phi_deg: spans more than 360 deg, got "
                         f"{list(spans['phi_deg'])}")
    elbow = raw["elbow"]
    hashable = isinstance(elbow, (int, str)) and not isinstance(elbow, bool)
    elbows = {"both": (1, -1), 1: (1,), -1: (-1,), "+1": (1,), "-1": (-1,)}.get(
        elbow if hashable else None)
    if elbows is None:
        raise InputError(f"task.workspace.elbow: both, +1 or -1, got {elbow!r}")
    return Workspace(spans["x_m"], spans["y_m"], spans["phi_deg"], elbows)


def _at_most(value: float, limit: float, field: str) -> float:
    if value > limit:
        raise InputError(f"{field}: {value:g} m is more than the limit of {limit:g} m (a value in mm?)")
    return value


def _positive(value: Any, field: str) -> float:
    v = number(value, field)
    if v <= 0.0:
        raise InputError(f"{field}: must be positive, got {v:g}")
    return v


def _parse_cases(table: Any) -> tuple[CaseSpec, ...]:
    if not isinstance(table, dict) or not table:
        raise InputError(f"task.cases: expected a non-empty mapping of cases, got {table!r}")
    cases = []
    for name, row in table.items():
        where = f"task.cases.{name}"
        if not isinstance(row, dict):
            raise InputError(f"{where}: expected {{label, dx, dy, dtheta}}, got {row!r}")
        check_keys(row, {"dx", "dy", "dtheta"}, {"label"}, where)
        factors = []
        for key in ("dx", "dy"):
            v = row[key]
            if v != "rho":
                v = number(v, f"{where}.{key}")
                if v < 0.0:
                    raise InputError(f"{where}.{key}: must not be negative, got {v:g}")
            factors.append(v)
        dth = number(row["dtheta"], f"{where}.dtheta")
        if dth < 0.0:
            raise InputError(f"{where}.dtheta: must not be negative, got {dth:g}")
        if all(f == 0 for f in factors) and dth == 0:
            raise InputError(f"{where}: has no misalignment (dx = dy = dtheta = 0)")
        cases.append(CaseSpec(str(name), str(row.get("label", name)), factors[0], factors[1], dth))
    return tuple(cases)


def contact_law(task: Task, stiffness: float | None = None) -> ContactLaw:
    """The task's compliant contact (stiffness overridable, for sensitivity studies)."""
    return ContactLaw(stiffness=task.contact_stiffness if stiffness is None else stiffness,
                      damping=task.contact_damping, friction=task.mu)


def load_limits(task: Task) -> LoadLimits:
    """What the parts may take, in the task's load mode (SPEC §2)."""
    return LoadLimits(mode=task.load_mode, Fx=task.Fx, Fy=task.Fy, tau_z=task.tau_z,
                      normal_max=task.normal_max)
