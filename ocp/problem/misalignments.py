"""The set of misalignments a part can come with: the box |dx|, |dy| ≤ d,
|dθz| ≤ dθ of the task, every sign, sampled by a scrambled Sobol sequence, and a case for
any point of it (`ocp.problem.cases.case_for`).

A point is a signed misalignment (dx, dy, dθz): its magnitudes are the case's misalignment,
its signs the case's sign pattern (SPEC §3). The paper's eight cases are points of the box
(corners and mid-points of edges of its positive orthant).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from models.errors import InputError
from ocp.problem.cases import Case, case_for
from ocp.problem.task import Task

SAMPLES = 256   # default number of Sobol points (a power of two keeps the sequence balanced)
SEED = 0        # default seed of the scrambling: the same points on every run


@dataclass(frozen=True)
class MisalignmentBox:
    """|dx|, |dy| ≤ d and |dθz| ≤ dθ (m, m, rad); `positive`: the paper's orthant alone
    (dx, dy, dθz ≥ 0)."""

    d: float
    dtheta: float
    positive: bool = False

    @classmethod
    def of(cls, task: Task, positive: bool = False) -> MisalignmentBox:
        return cls(task.d, task.dtheta, positive)

    @property
    def half(self) -> np.ndarray:
        return np.array([self.d, self.d, self.dtheta])

    @property
    def lower(self) -> np.ndarray:
        return np.zeros(3) if self.positive else -self.half

    @property
    def upper(self) -> np.ndarray:
        return self.half

    def bounds(self) -> list[tuple[float, float]]:
        return [(float(lo), float(hi)) for lo, hi in zip(self.lower, self.upper)]

    def scaled(self, points: np.ndarray) -> np.ndarray:
        """Points of the unit cube [0, 1]³ mapped onto the box."""
        return self.lower + np.asarray(points, float) * (self.upper - self.lower)

    def unit(self, points: np.ndarray) -> np.ndarray:
        """The inverse of `scaled` (0 along a direction the box does not extend in)."""
        width = self.upper - self.lower
        return np.divide(np.asarray(points, float) - self.lower, width,
                         out=np.zeros(np.broadcast(points, width).shape), where=width > 0.0)

    def clip(self, points: np.ndarray) -> np.ndarray:
        return np.clip(points, self.lower, self.upper)

    def contains(self, points: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
        p = np.atleast_2d(points)
        slack = rtol * self.half
        return np.all((p >= self.lower - slack) & (p <= self.upper + slack), axis=1)


def sobol_points(box, n: int = SAMPLES, seed: int = SEED) -> np.ndarray:
    """n points of the box (n, 3), or of any set with its interface (an uncertainty set: n,
    its dims), from a scrambled Sobol sequence with this seed: the same points on every run
    and machine. A count that is not a power of two is allowed (scipy
    warns that the sequence's balance then suffers; the warning is silenced here)."""
    from scipy.stats import qmc

    if n < 1:
        raise InputError(f"samples: must be at least 1, got {n}")
    sampler = qmc.Sobol(d=len(box.lower), scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        unit = sampler.random(n)
    return box.scaled(unit)


def grid_points(box: MisalignmentBox, nx: int, ny: int, ntheta: int) -> np.ndarray:
    """The box's regular grid of nx × ny × nθ points (ends included), rows (dx, dy, dθz)."""
    axes = [np.linspace(lo, hi, k) for lo, hi, k in zip(box.lower, box.upper, (nx, ny, ntheta))]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([m.ravel() for m in mesh])


def signed(case: Case) -> np.ndarray:
    """A case's point of the box: its misalignment times its signs."""
    return case.signs * case.misalignment


def cases_at(task: Task, points: np.ndarray, prefix: str = "m") -> list[Case]:
    """The case of every point (rows dx, dy, dθz), named prefix0000, prefix0001, …; a point
    with no misalignment at all (the aligned part, which nothing constrains) is refused."""
    points = np.atleast_2d(np.asarray(points, float))
    return [case_for(task, *p, name=f"{prefix}{k:04d}", label="sampled",
                     where=f"misalignment {prefix}{k:04d}") for k, p in enumerate(points)]


def deepest_case(task: Task, cases: list[Case]) -> Case:
    """The deepest of the cases and of the task's box: its corner (d, d, dθ) is through the
    chamfer last of every point (depth D tan α + z_r(dθ), D = max(|dx|, |dy|)), so that once
    z is below both every point of the box is in the hole."""
    corner = case_for(task, task.d, task.d, task.dtheta, name="corner", label="box")
    return max([*cases, corner], key=lambda c: c.chamfer_end)
