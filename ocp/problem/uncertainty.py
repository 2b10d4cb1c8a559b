"""The parts a plan must be safe for: every misalignment of the task's box and every value of
the task's and the robot's uncertain numbers within their ranges (the uncertainty set).

A point of the set is (dx, dy, dθz, v_1 … v_m): a signed misalignment, then one value per
uncertain number (`models.parameters.Uncertain`, in the order of `numbers`). Its scenario is
the case of that misalignment (`ocp.problem.cases.case_for`) in the task at those values (the
chamfer, the peg, the clearance: its geometry; the stiffness, damping and friction: its own
contact law) inserted by the robot at those values (its own arm): each point is simulated
with its own numbers. A task and robot without ranges give the misalignment box alone
(m = 0), and the same points.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import replace

import numpy as np

from models.contact import ContactLaw
from models.parameters import Uncertain
from models.robot import RobotParameters, robot_at
from ocp.problem.cases import Case, case_for
from ocp.problem.misalignments import MisalignmentBox, grid_points, signed
from ocp.problem.task import Task, contact_law, task_at

# how each uncertain number reads off a scenario's case (the inverse of `scenario`)
_TASK_FIELDS = {
    "chamfer_deg": lambda c, law: float(np.degrees(np.arctan(c.tan_alpha))),
    "peg_width_m": lambda c, law: float(c.peg_width),
    "hole.clearance_m": lambda c, law: float(c.clearance),
    "loads.mu": lambda c, law: float(law.friction),
    "contact.stiffness_N_m": lambda c, law: float(law.stiffness),
    "contact.damping_s_m": lambda c, law: float(law.damping),
}
# how each is shown: unit, factor from SI, a short name
SHOWN = {"chamfer_deg": ("deg", 1.0, "chamfer"), "peg_width_m": ("mm", 1e3, "peg width"),
         "hole.clearance_m": ("µm", 1e6, "clearance"), "loads.mu": ("", 1.0, "friction"),
         "contact.stiffness_N_m": ("N/m", 1.0, "contact stiffness"),
         "contact.damping_s_m": ("s/m", 1.0, "contact damping")}
ROBOT_SHOWN = {"k": ("N m/rad", 1.0, "joint stiffness"), "I": ("kg m²", 1.0, ""),
               "m": ("kg", 1.0, ""), "a": ("m", 1.0, ""), "c": ("N m s/rad", 1.0, "joint damping"),
               "damping_ratio": ("", 1.0, "damping ratio"),
               "lateral_compliance": ("µm/N", 1e6, "gripper give")}


def shown(u: Uncertain) -> tuple[str, float, str]:
    """(unit, factor from SI, name) to show an uncertain number with."""
    if u.field in SHOWN:
        return SHOWN[u.field]
    name = u.field.rsplit(".", 1)[-1]
    base = name.split("[")[0]
    key = base if base in ROBOT_SHOWN else base[0]
    unit, factor, label = ROBOT_SHOWN.get(key, ("", 1.0, ""))
    if label == "joint stiffness" and "[" in name:
        label = f"joint {int(name.split('[')[1][:-1]) + 1} stiffness"
    return unit, factor, label or name


class UncertaintySet:
    """The box × the ranges of `numbers` (the task's, then the robot's), with the box's
    interface over all its dimensions: `lower`, `upper`, `scaled`, `unit`, `clip`,
    `contains`."""

    def __init__(self, task: Task, robot: RobotParameters, box: MisalignmentBox | None = None,
                 numbers: tuple[Uncertain, ...] | None = None):
        self.task, self.robot = task, robot
        self.box = box or MisalignmentBox.of(task)
        self.numbers = tuple(task.ranges + robot.ranges) if numbers is None else numbers
        self.law = contact_law(task)

    @classmethod
    def nominal(cls, task: Task, robot: RobotParameters) -> UncertaintySet:
        """The box alone: every uncertain number at its nominal value."""
        return cls(task, robot, numbers=())

    @property
    def fields(self) -> list[str]:
        return [u.field for u in self.numbers]

    @property
    def dims(self) -> int:
        return 3 + len(self.numbers)

    @property
    def lower(self) -> np.ndarray:
        return np.r_[self.box.lower, [u.lo for u in self.numbers]]

    @property
    def upper(self) -> np.ndarray:
        return np.r_[self.box.upper, [u.hi for u in self.numbers]]

    @property
    def nominal_values(self) -> np.ndarray:
        return np.array([u.nominal for u in self.numbers])

    @property
    def positive(self) -> bool:
        return self.box.positive

    def bounds(self) -> list[tuple[float, float]]:
        return [(float(lo), float(hi)) for lo, hi in zip(self.lower, self.upper)]

    def scaled(self, points: np.ndarray) -> np.ndarray:
        """Points of the unit cube mapped onto the set."""
        return self.lower + np.asarray(points, float) * (self.upper - self.lower)

    def unit(self, points: np.ndarray) -> np.ndarray:
        """The inverse of `scaled` (0 along a direction the set does not extend in)."""
        points = np.asarray(points, float)
        width = self.upper - self.lower
        return np.divide(points - self.lower, width, out=np.zeros(np.broadcast(points, width).shape),
                         where=width > 0.0)

    def clip(self, points: np.ndarray) -> np.ndarray:
        return np.clip(points, self.lower, self.upper)

    def contains(self, points: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
        p = np.atleast_2d(points)
        slack = rtol * np.maximum(np.abs(self.upper), np.abs(self.lower))
        return np.all((p >= self.lower - slack) & (p <= self.upper + slack), axis=1)

    # -- scenarios --------------------------------------------------------------------------

    def at_nominal(self, misalignments: np.ndarray) -> np.ndarray:
        """Points of the set at these signed misalignments (rows), every number nominal."""
        m = np.atleast_2d(np.asarray(misalignments, float))
        return np.column_stack([m, np.tile(self.nominal_values, (len(m), 1))])

    def lattice(self) -> np.ndarray:
        """The box's lattice (corners, edge mid-points, face centres) at the nominal values,
        the aligned point left out."""
        grid = grid_points(self.box, 3, 3, 3)
        return self.at_nominal(grid[np.any(grid != 0.0, axis=1)])

    def vertices(self) -> np.ndarray:
        """Every combination of the ranges' ends (2^m rows of the numbers' values)."""
        ends = [(u.lo, u.hi) for u in self.numbers]
        return np.array(list(itertools.product(*ends))).reshape(-1, len(self.numbers))

    def values(self, point: np.ndarray) -> dict[str, float]:
        """The uncertain numbers' values at a point."""
        return dict(zip(self.fields, (float(v) for v in np.asarray(point)[3:])))

    def scenario(self, point: np.ndarray, name: str, label: str = "sampled") -> Case:
        """The case of a point: its misalignment in the task at its values, with its own
        contact law and robot where they differ from the nominal ones."""
        point = np.asarray(point, float)
        task, law, robot = self._at(tuple(float(v) for v in point[3:]))
        case = case_for(task, *point[:3], name=name, label=label, where=f"misalignment {name}")
        return replace(case, contact=law, robot=robot)

    def scenarios(self, points: np.ndarray, prefix: str = "m", label: str = "sampled"
                  ) -> list[Case]:
        points = np.atleast_2d(np.asarray(points, float))
        return [self.scenario(p, f"{prefix}{k:04d}", label) for k, p in enumerate(points)]

    def point_of(self, case: Case) -> np.ndarray:
        """A case's point of the set (its misalignment and the values it comes with)."""
        law = case.contact or self.law
        robot = case.robot or self.robot
        values = []
        for u in self.numbers:
            if u.field in _TASK_FIELDS:
                values.append(_TASK_FIELDS[u.field](case, law))
            else:
                values.append(_robot_value(robot, u.field))
        return np.r_[signed(case), values]

    @functools.lru_cache(maxsize=8192)  # noqa: B019 - one set per task, kept for its life
    def _at(self, values: tuple[float, ...]) -> tuple[Task, ContactLaw | None,
                                                       RobotParameters | None]:
        """The task, the contact law (None: the nominal) and the robot (None: the nominal)
        at the numbers' values."""
        task_values = {u.field: v for u, v in zip(self.numbers, values)
                       if not u.field.startswith("robot.") and v != u.nominal}
        robot_values = {u.field: v for u, v in zip(self.numbers, values)
                        if u.field.startswith("robot.") and v != u.nominal}
        task = task_at(self.task, task_values) if task_values else self.task
        law = contact_law(task)
        robot = robot_at(self.robot, robot_values) if robot_values else None
        return task, (None if law == self.law else law), robot

    def deepest(self, cases: list[Case]) -> Case:
        """The deepest of the cases and of the set: the box's corner (d, d, dθ) at every
        combination of the geometric numbers' ends (the chamfer's end grows with each |d| and
        shrinks with the clearance, but the chamfer and the peg's width act both ways), so
        that once z is below it every point of the set is in the hole."""
        corner = np.r_[self.box.d, self.box.d, self.box.dtheta]
        geometric = [k for k, u in enumerate(self.numbers)
                     if u.field in ("chamfer_deg", "peg_width_m", "hole.clearance_m")]
        candidates = []
        for ends in itertools.product(*[(self.numbers[k].lo, self.numbers[k].hi)
                                        for k in geometric]):
            values = self.nominal_values.copy()
            values[geometric] = ends
            candidates.append(self.scenario(np.r_[corner, values], "corner", "box"))
        return max([*cases, *candidates], key=lambda c: c.chamfer_end)

    # -- what it says -------------------------------------------------------------------------

    def describe(self) -> str:
        """One line: the box and every range."""
        parts = [f"misalignment box ±{self.box.d * 1e6:g} µm ±{self.box.dtheta * 1e3:g} mrad"]
        for u in self.numbers:
            unit, factor, name = shown(u)
            parts.append(f"{name} {u.lo * factor:.4g}–{u.hi * factor:.4g}"
                         + (f" {unit}" if unit else ""))
        return ", ".join(parts)

    def summary(self) -> list[dict]:
        return [{"field": u.field, "nominal": u.nominal, "range": [u.lo, u.hi],
                 "source": u.source} for u in self.numbers]


def _robot_value(robot: RobotParameters, field: str) -> float:
    name = field.removeprefix("robot.").split(".", 1)[1]
    if name.endswith("]"):
        vector, index = name[:-1].split("[")
        return float(getattr(robot, vector)[int(index)])
    return float(getattr(robot, "gripper_compliance" if name == "lateral_compliance" else name))
