"""Geometrical compatibility of the chamfer crossing (Section 2.2, Eqs. 1–4, SPEC §3).

The allowable insertion of a case is a minimum of smooth pieces ("branches"): one per
chamfer face in contact, the caps where a face or the corner has been cleared, and the
rotational lift-up. The pieces are CasADi Functions of the deflection Δ = [Δx, Δy, Δθz] and
of the case's parameters, so the same expressions evaluate simulated series and serve as
smooth path constraints inside an optimisation (z ≤ g ⇔ z ≤ every branch).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from models.compiled import Columns
from models.peg_hole import chamfer_depth, lift_up

# Case parameters, in this order, for every Function below.
PARAMETERS = ("tan_alpha", "b", "dx", "dy", "dtheta", "sx", "sy", "stheta")


@dataclass(frozen=True)
class Structure:
    """Which pieces a case has: faces met (x, y) and a rotational misalignment."""

    face_x: bool
    face_y: bool
    rotation: bool


@cache
def branch_function(structure: Structure) -> ca.Function:
    """Branches(Δ, p) -> [varying pieces], with g = min(varying pieces, depth) (SPEC §3).

    Pieces, for D = max(dx, dy):
      translational  tan α (D − d_j + s_j Δ_j) for each face j met        (Eq. 1)
                     tan α D                    its cap (face cleared)
      rotational     z_r(dθ) − z_r(dθ − s_θ Δθz)                           (Eqs. 2–3)
                     z_r(dθ)                    its cap (corner cleared)
    g = translational minimum + rotational minimum = the minimum of all sums; the sum of the
    two caps is the depth h, a constant, left out of the list.
    """
    delta = ca.SX.sym("delta", 3)
    p = ca.SX.sym("p", len(PARAMETERS))
    tan_a, b, dx, dy, dth, sx, sy, sth = ca.vertsplit(p)
    D = ca.fmax(dx, dy)
    trans: list[ca.SX] = []
    if structure.face_x:
        trans.append(tan_a * (D - dx + sx * delta[0]))
    if structure.face_y:
        trans.append(tan_a * (D - dy + sy * delta[1]))
    trans_cap = tan_a * D if trans else ca.SX(0)
    if structure.rotation:
        z_full = lift_up(dth, b, tan_a)
        rot = [z_full - lift_up(dth - sth * delta[2], b, tan_a)]
        rot_cap = z_full
    else:
        rot, rot_cap = [], ca.SX(0)
    pieces = [t + r for t in trans for r in rot] + [t + rot_cap for t in trans]
    pieces += [trans_cap + r for r in rot]
    name = "branches_" + "".join(k for k, on in zip("xyr", (structure.face_x, structure.face_y,
                                                             structure.rotation)) if on)
    return ca.Function(name, [delta, p], [ca.vertcat(*pieces)], ["delta", "p"], ["branches"])


@cache
def allowable_function(structure: Structure) -> ca.Function:
    """g(Δ, p): the allowable insertion of Eq. 4, generalised as in SPEC §3."""
    delta = ca.SX.sym("delta", 3)
    p = ca.SX.sym("p", len(PARAMETERS))
    g = ca.mmin(ca.vertcat(branch_function(structure)(delta, p), depth_expression(p)))
    return ca.Function("allowable_insertion", [delta, p], [g], ["delta", "p"], ["g"])


@cache
def allowable_columns(structure: Structure, batch: int) -> Columns:
    """`allowable_function` evaluated at many deflections at once on numpy memory, `batch` a
    call, its map compiled (`models.compiled`, keyed by its code): (Δ (n, 3), p) -> [g (n, 1)]."""
    f = allowable_function(structure)
    tag = "".join("1" if flag else "0" for flag in
                  (structure.face_x, structure.face_y, structure.rotation))
    return Columns(f, shared=[1], batch=batch, compile_as=f"allowable_insertion_{tag}")


def allowable_at(structure: Structure, delta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """g (Eq. 4 generalised) at deflections Δ of shape (n, 3), compiled: (n,). The baseline
    evaluates it on whole responses and at its bisections' single points."""
    n = len(delta)
    batch = 8 if n <= 8 else 32 if n <= 32 else 128 if n <= 1024 else 1024   # the padding is evaluated too
    return allowable_columns(structure, batch)(delta, p)[0].ravel()


def depth_expression(p):
    """h = D tan α + z_r(dθ) of the case parameters p: the insertion at which the case is in
    the hole."""
    return chamfer_depth(*(p[i] for i in range(5)))
