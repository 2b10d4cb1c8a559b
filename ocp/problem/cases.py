"""The misalignment cases (Fig. 2, Fig. 12, SPEC §3) built from the task's case table."""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.errors import InputError
from models.peg_hole import MisalignedPeg
from ocp.problem.compatibility import Structure, allowable_at, branch_function
from ocp.problem.task import Task


@dataclass(frozen=True)
class Case(MisalignedPeg):
    """A row of the case table: a misaligned peg (its misalignment, signs and allowable loads)
    with its label, and what the paper's rigid plan asks of it (Eq. 4).

    Loads w = [Fx, Fy, τz] lie in s_j·[0, allowable_j] for the directions j the case is
    misaligned in, and are 0 in the others.
    """

    label: str = ""
    rigid_clearance: bool = False   # the rigid plan counts the hole's clearance (task option)

    @property
    def depth(self) -> float:
        """h_i = D tan α + z_r(dθ): the insertion at which the rigid plan counts the case as
        through the chamfer (SPEC §3, no clearance); with `rigid_clearance`, the chamfer's
        lower edge h_i − c tan α (Eq. 4 with the clearance, MODEL.md §11), m."""
        return self.chamfer_end if self.rigid_clearance else self.chamfer_depth

    @functools.cached_property   # asked at every evaluation of g (the baseline's bisections)
    def structure(self) -> Structure:
        dx, dy, dth = self.misalignment
        return Structure(face_x=dx > 0.0, face_y=dy > 0.0, rotation=dth > 0.0)

    @functools.cached_property
    def parameters(self) -> np.ndarray:
        """The parameter vector of ocp.problem.compatibility (tan α, b, dx, dy, dθ, sx, sy, sθ),
        read-only (one array per case, shared by every call)."""
        p = np.r_[self.tan_alpha, self.peg_width, self.misalignment, self.signs]
        p.flags.writeable = False
        return p

    @property
    def load_step(self) -> np.ndarray:
        """The allowable loads applied in full: the paper's step input (Section 3.1)."""
        return self.signs * self.allowable

    @property
    def load_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.minimum(0.0, self.load_step)
        hi = np.maximum(0.0, self.load_step)
        return lo, hi

    def allowable_insertion(self, delta: np.ndarray) -> np.ndarray:
        """g_i for deflections Δ of shape (n, 3) or (3,) (Eq. 4 generalised)."""
        return allowable_at(self.structure, np.atleast_2d(delta), self.parameters)

    def branches(self, delta: ca.SX | ca.MX) -> ca.SX | ca.MX:
        return branch_function(self.structure)(delta, self.parameters)


def case_for(task: Task, dx: float, dy: float, dtheta: float, name: str = "",
             label: str = "", where: str = "misalignment") -> Case:
    """The case of one misalignment (dx, dy, dθz), each of either sign (SPEC §3): the
    magnitudes are its misalignment, their signs its sign pattern (+ where 0), and it acts
    with the task's allowable loads in every direction it is misaligned in. `where` names the
    input in an error."""
    signed = np.array([dx, dy, dtheta], float)
    mis = np.abs(signed)
    if not np.all(np.isfinite(signed)):
        raise InputError(f"{where}: not a finite misalignment: {tuple(signed.tolist())}")
    if not np.any(mis > 0.0):
        raise InputError(f"{where}: has no misalignment")
    if mis[2] >= np.pi / 4:
        raise InputError(f"{where}.dtheta: misalignment {mis[2]:g} rad is not below pi/4")
    full = np.array(task.allowable_lateral())
    return Case(name=name, label=label, misalignment=mis, signs=np.where(signed < 0.0, -1.0, 1.0),
                allowable=np.where(mis > 0.0, full, 0.0), tan_alpha=task.tan_alpha,
                peg_width=task.peg_width, clearance=task.clearance,
                rigid_clearance=task.rigid_clearance)


def build_cases(task: Task) -> list[Case]:
    """The task's cases, and with `signs: all` every sign pattern of the multi-direction ones."""
    cases = []
    for spec in task.cases:
        factors = [task.rho if f == "rho" else f for f in (spec.dx, spec.dy)]
        mis = np.array([factors[0] * task.d, factors[1] * task.d, spec.dtheta * task.dtheta])
        if not np.any(mis > 0.0):
            raise InputError(f"task.cases.{spec.name}: has no misalignment with rho = {task.rho:g}")
        acting = mis > 0.0
        patterns = [np.ones(3)]
        if task.signs == "all" and acting.sum() >= 2:
            idx = np.flatnonzero(acting)
            patterns = []
            for combo in itertools.product((1.0, -1.0), repeat=len(idx)):
                s = np.ones(3)
                s[idx] = combo
                patterns.append(s)
        for s in patterns:
            suffix = "" if np.all(s > 0) else "".join(
                "+" if s[j] > 0 else "-" for j in np.flatnonzero(acting))
            cases.append(case_for(task, *(s * mis), name=spec.name + suffix, label=spec.label,
                                  where=f"task.cases.{spec.name}"))
    return cases


def insertion_depth(cases: list[Case]) -> float:
    """H = max_i h_i: the whole crossing ends when every case is in the hole."""
    return max(c.depth for c in cases)
