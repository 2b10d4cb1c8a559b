"""The square peg over its chamfered hole: the geometry that the contact and the plans share
(Section 2.2, Eq. 2, SPEC §3).

A `MisalignedPeg` is one part as it comes: misaligned by (dx, dy, dθ) ≥ 0 with a sign pattern
s_j = ±1, a peg of width b over a chamfer of angle α, and the loads its parts may take in each
direction. The problem layer (`ocp.problem.cases`) adds to it what the paper's rigid plan
needs (Eq. 4); the contact law (`models.contact`) needs only this.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from models.contact import ContactLaw
    from models.robot import RobotParameters


def lift_up(theta, b, tan_alpha):
    """z_r(θ): the peg's lift-up from a rotational misalignment θ (Eq. 2). Numbers or CasADi
    expressions."""
    cs = ca.cos(theta) + ca.sin(theta) if isinstance(theta, (ca.SX, ca.MX)) else (
        np.cos(theta) + np.sin(theta))
    return 0.5 * b * tan_alpha * (1.0 - 1.0 / cs)


def chamfer_depth(tan_alpha, b, dx, dy, dtheta):
    """h = D tan α + z_r(dθ), D = max(dx, dy): the insertion from first contact at which the
    peg is through the chamfer. Numbers or CasADi expressions."""
    D = ca.fmax(dx, dy) if isinstance(dx, (ca.SX, ca.MX)) else max(dx, dy)
    return D * tan_alpha + lift_up(dtheta, b, tan_alpha)


def corner_excursion(psi, b, tan_alpha):
    """u(ψ) = sign(ψ) z_r(|ψ|) / tan α: how far the corner at the positive end of a side's
    edge reaches past the unrotated square's side, in lateral units (≈ (b/2) ψ; the one at
    the other end reaches −u(ψ)); |u| is SPEC §7's excursion of the leading corner. Odd and
    C¹ in ψ. Numbers or CasADi expressions."""
    if isinstance(psi, (ca.SX, ca.MX)):   # a branch each side, so that u'(0) = b/2 exactly
        return ca.if_else(psi >= 0, lift_up(psi, b, tan_alpha),
                          -lift_up(-psi, b, tan_alpha)) / tan_alpha
    psi = np.asarray(psi, float)
    return np.sign(psi) * lift_up(np.abs(psi), b, tan_alpha) / tan_alpha


@dataclass(frozen=True)
class MisalignedPeg:
    """A misalignment (dx, dy, dθ) ≥ 0 of a square peg over its chamfered hole, with its sign
    pattern and the allowable |load| per direction (0 where the case does not act).

    z is measured from the first contact at zero clearance (the paper's convention, so every
    case shares one insertion profile); the hole has a per-side radial clearance c, so the
    chamfer's lower edge lies at h_c = h − c tan α and below it the hole's straight walls.

    A part may come with its own contact law and arm (`contact`, `robot`: the values an
    uncertain stiffness, damping or joint takes for it); None is the task's."""

    name: str
    misalignment: np.ndarray   # (dx, dy, dθ): m, m, rad
    signs: np.ndarray          # s_j = ±1 for (x, y, θz)
    allowable: np.ndarray      # allowable |load| per direction, 0 where not acting
    tan_alpha: float
    peg_width: float
    clearance: float = 0.0     # c: per-side radial clearance of the hole, m
    contact: ContactLaw | None = None       # the contact law it meets, if not the task's
    robot: RobotParameters | None = None    # the arm that inserts it, if not the task's

    @property
    def acting(self) -> np.ndarray:
        return self.allowable > 0.0

    @property
    def chamfer_depth(self) -> float:
        """h = D tan α + z_r(dθ): where the chamfer would end at zero clearance, m."""
        dx, dy, dth = self.misalignment
        return float(chamfer_depth(self.tan_alpha, self.peg_width, dx, dy, dth))

    @property
    def chamfer_end(self) -> float:
        """h_c = h − c tan α: the chamfer's lower edge; deeper, the peg is in the hole."""
        return self.chamfer_depth - self.clearance * self.tan_alpha
