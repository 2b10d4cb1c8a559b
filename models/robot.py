"""The robot's parameter file (Appendix A.2): reading, unit conversion and physical checks."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from models.errors import InputError
from models.lagrangian import INERTIAL, SYMBOLIC
from models.parameters import (
    Uncertain,
    check_keys,
    positive,
    quantity,
    quantity_range,
    read_yaml,
)

DEFAULT_ROBOT = Path(__file__).with_name("ibm7545.yaml")

_LINKS = {
    "m1": "mass", "m2": "mass", "m3": "mass",
    "a1": "length", "a2": "length", "a1_star": "length", "a2_star": "length",
    "I1": "inertia", "I2": "inertia", "I3": "inertia",
}
_SI_UNIT = {"mass": "kg", "length": "m", "inertia": "kg m^2"}
FIELD_OF = {"gripper_compliance": "lateral_compliance"}   # attribute -> its file name
MAX_LENGTH_M = 10.0   # a link longer than this is a value in mm written with unit m (MODEL.md §9, 37)


@dataclass(frozen=True)
class RobotParameters:
    """A three-joint compliant SCARA (Fig. 5), SI units."""

    name: str
    m1: float
    m2: float
    m3: float
    a1: float
    a2: float
    a1_star: float
    a2_star: float
    I1: float
    I2: float
    I3: float
    k: tuple[float, float, float]
    c: tuple[float, float, float]
    theta0: tuple[float, float, float]
    v_max: float
    a_max: float
    gripper_compliance: float = 0.0   # m/N, lateral (x and y of {H}), massless, in series
    damping_ratio: tuple[float, float, float] = (0.0, 0.0, 0.0)   # modal ζ, slowest mode first
    sources: tuple[tuple[str, str], ...] = ()
    ranges: tuple[Uncertain, ...] = ()    # the uncertain numbers (`robot_at`), SI

    def replace(self, **changes: float) -> RobotParameters:
        """A copy with some parameters changed, checked like a file would be; a changed
        parameter's range is dropped (it is now a value)."""
        data = {**asdict(self), **changes}
        fields = {FIELD_OF.get(name, name) for name in changes}
        data["ranges"] = tuple(u for u in self.ranges
                               if u.field.split(".")[-1].split("[")[0] not in fields)
        data["sources"] = self.sources
        robot = RobotParameters(**data)
        check_robot(robot)
        return robot

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("sources")
        d.pop("ranges")
        return {key: (list(v) if isinstance(v, tuple) else v) for key, v in d.items()}


def load_robot(path: str | Path = DEFAULT_ROBOT) -> RobotParameters:
    """Read and check a robot file; every problem is a one-line InputError."""
    data = read_yaml(path, "robot")
    check_keys(data, {"name", "links", "joints", "configuration", "z_axis"}, {"gripper"},
               "robot")
    for section in ("links", "joints", "configuration", "z_axis"):
        if not isinstance(data[section], dict):
            raise InputError(f"robot.{section}: expected a mapping, got {data[section]!r}")
    check_keys(data["links"], set(_LINKS), set(), "robot.links")
    check_keys(data["joints"], {"k"}, {"c", "damping_ratio"}, "robot.joints")
    check_keys(data["configuration"], {"theta0"}, set(), "robot.configuration")
    check_keys(data["z_axis"], {"v_max", "a_max"}, set(), "robot.z_axis")

    values = {name: quantity(data["links"][name], kind, f"robot.links.{name}")
              for name, kind in _LINKS.items()}
    joints = data["joints"]
    k = quantity(joints["k"], "stiffness", "robot.joints.k", size=3)
    c = (quantity(joints["c"], "damping", "robot.joints.c", size=3)
         if "c" in joints else np.zeros(3))
    zeta = (quantity(joints["damping_ratio"], "ratio", "robot.joints.damping_ratio", size=3)
            if "damping_ratio" in joints else np.zeros(3))
    theta0 = quantity(data["configuration"]["theta0"], "angle", "robot.configuration.theta0", 3)
    zaxis = data["z_axis"]
    # converted before their sources are read below: quantity() checks each entry's shape
    v_max = quantity(zaxis["v_max"], "speed", "robot.z_axis.v_max")
    a_max = quantity(zaxis["a_max"], "acceleration", "robot.z_axis.a_max")
    gripper = data.get("gripper", {})
    if not isinstance(gripper, dict):
        raise InputError(f"robot.gripper: expected a mapping, got {gripper!r}")
    check_keys(gripper, set(), {"lateral_compliance"}, "robot.gripper")
    compliance = (quantity(gripper["lateral_compliance"], "compliance",
                           "robot.gripper.lateral_compliance")
                  if "lateral_compliance" in gripper else 0.0)
    for section in ("configuration", "z_axis"):
        for name, entry in data[section].items():
            if isinstance(entry, dict) and "range" in entry:
                raise InputError(f"robot.{section}.{name}: may not carry a range (the cell's "
                                 "layout and the axis's limits are known)")
    sources = [(f"links.{n}", data["links"][n]["source"]) for n in _LINKS]
    sources += [("joints.k", joints["k"]["source"]),
                ("configuration.theta0", data["configuration"]["theta0"]["source"]),
                ("z_axis.v_max", zaxis["v_max"]["source"]),
                ("z_axis.a_max", zaxis["a_max"]["source"])]
    robot = RobotParameters(
        name=str(data["name"]), **values,
        k=tuple(float(v) for v in k), c=tuple(float(v) for v in c),
        damping_ratio=tuple(float(v) for v in zeta),
        theta0=tuple(float(v) for v in theta0),
        v_max=v_max, a_max=a_max,
        gripper_compliance=float(compliance),
        sources=tuple(sources),
    )
    check_robot(robot)     # the nominal first: its error names the value, not a range
    ranges = [u for name, kind in _LINKS.items()
              for u in quantity_range(data["links"][name], kind, f"robot.links.{name}")]
    ranges += [u for name, kind in (("k", "stiffness"), ("c", "damping"),
                                    ("damping_ratio", "ratio")) if name in joints
               for u in quantity_range(joints[name], kind, f"robot.joints.{name}", 3)]
    if "lateral_compliance" in gripper:
        ranges += quantity_range(gripper["lateral_compliance"], "compliance",
                                 "robot.gripper.lateral_compliance")
    robot = dataclasses.replace(robot, ranges=tuple(ranges))
    for u in ranges:      # each end as physical as the nominal robot
        for end, v in (("low", u.lo), ("high", u.hi)):
            try:
                check_robot(robot_at(robot, {u.field: v}))
            except InputError as exc:
                raise InputError(f"{u.field}.range: at its {end} end {v:g}: {exc}") from None
    return robot


def robot_at(robot: RobotParameters, values: dict[str, float]) -> RobotParameters:
    """The robot with some uncertain numbers at other values (their fields as in `ranges`:
    "robot.links.I2", "robot.joints.k[0]", "robot.gripper.lateral_compliance"), unchecked
    (the ranges' ends were) and without ranges."""
    changes: dict = {}
    for field, value in values.items():
        name = field.removeprefix("robot.").split(".", 1)[1]
        if name.endswith("]"):
            vector, index = name[:-1].split("[")
            current = list(changes.get(vector, getattr(robot, vector)))
            current[int(index)] = float(value)
            changes[vector] = tuple(current)
        else:
            changes["gripper_compliance" if name == "lateral_compliance" else name] = float(value)
    return dataclasses.replace(robot, **changes, ranges=())


def check_robot(robot: RobotParameters) -> None:
    """Physical checks: positive masses, lengths and stiffness; M(θ) positive definite; θ0 regular."""
    for name, kind in _LINKS.items():
        value = getattr(robot, name)
        where = f"robot.links.{name}"
        if name.startswith("I") or name.endswith("_star"):
            if value < 0.0:
                raise InputError(f"{where}: must not be negative, got {value:g} {_SI_UNIT[kind]}")
        else:
            positive(value, where, unit=_SI_UNIT[kind])
        if kind == "length" and value > MAX_LENGTH_M:
            raise InputError(f"{where}: {value:g} m is more than the limit of {MAX_LENGTH_M:g} m "
                             "(a value in mm? give unit: mm)")
    for i, ki in enumerate(robot.k):
        positive(ki, f"robot.joints.k[{i}]", unit="N m/rad")
    for i, ci in enumerate(robot.c):
        if ci < 0.0:
            raise InputError(f"robot.joints.c[{i}]: must not be negative, got {ci:g} N m s/rad")
    for i, zi in enumerate(robot.damping_ratio):
        if not 0.0 <= zi < 1.0:
            raise InputError(f"robot.joints.damping_ratio[{i}]: a modal damping ratio in [0, 1), "
                             f"got {zi:g}")
    positive(robot.v_max, "robot.z_axis.v_max", unit="m/s")
    positive(robot.a_max, "robot.z_axis.a_max", unit="m/s^2")
    if not robot.gripper_compliance >= 0.0:
        raise InputError(f"robot.gripper.lateral_compliance: must not be negative, got "
                         f"{robot.gripper_compliance:g} m/N")

    # M depends on θ2 only; check its smallest eigenvalue all round the joint.
    worst = min(np.linalg.eigvalsh(mass_matrix_numeric(robot, q2))[0]
                for q2 in np.linspace(0.0, 2.0 * np.pi, 73))
    if worst <= 1e-12:
        name = "I3" if robot.I3 <= 0.0 else "I1"
        raise InputError(f"robot.links.{name}: {getattr(robot, name):g} kg m^2 makes M(θ) not "
                         f"positive definite (smallest eigenvalue {worst:.3g})")

    s2 = np.sin(robot.theta0[1])
    if abs(s2) < 1e-3:
        raise InputError(f"robot.configuration.theta0[1]: {np.degrees(robot.theta0[1]):g} deg is "
                         "a singular configuration (arm stretched or folded, sin θ2 = 0)")


def inertial_vector(robot: RobotParameters) -> np.ndarray:
    """The inertial parameters P of `models.lagrangian`'s functions, in the order of INERTIAL."""
    return np.array([getattr(robot, name) for name in INERTIAL])


def mass_matrix_numeric(robot: RobotParameters, theta2: float) -> np.ndarray:
    """M(θ) of a robot at θ2 (M does not depend on θ1, θ3)."""
    return np.array(SYMBOLIC["mass_matrix"]([0.0, theta2, 0.0], inertial_vector(robot)))
