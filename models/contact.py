"""The compliant contact of the whole hole: both sides of the chamfer, the walls below it and
a clearance; the loads follow from the penetration (SPEC §7).

Per case, with Δ the hand's deflection and z measured from the case's first contact at zero
clearance (the paper's convention):

    e_j = d_j − s_j Δ_j            residual offset in j ∈ {x, y} (d_j at rest, 0 aligned)
    ψ   = dθ − s_θ Δθz             residual rotation
    u(ψ) = z_r(|ψ|) / tan α        the rotated square's corner excursion (Eq. 2, ≈ (b/2)|ψ|)
    o_jσ = σ e_j − c + u(ψ)        how far the peg's edge on side (j, σ) reaches past the
                                   hole's (σ = +1 the side the misalignment points to)

Each of the four sides carries one unilateral contact with a vertical-equivalent penetration

    p = min(z, h_c) − h_c + o tan α,   h_c = h − c tan α (the chamfer's lower edge),

which is the chamfer face's penetration while z ≤ h_c and o tan α on the wall below it, and a
Hunt–Crossley reaction with linear stiffness, λ = k p (1 + c_c ṗ) while p > 0 (clipped at 0).
On the face its force on the peg is (λ tan α, λ), normal to the face, N = λ / cos α; on the
wall it is lateral, N = λ tan α: the wall's lateral stiffness k tan² α makes the lateral force
continuous at the edge. The edge is rounded over EDGE_RADIUS of z: across it the insertion
rate's share of ṗ and the face's friction fade out and the wall's friction (along z) fades in,
so that no force jumps there. By virtual work the hand feels w = −λ tan α ∇_Δ o per side (the
lateral push toward alignment and the corner's moment), less the friction's lateral part.
Coulomb friction μ N opposes the sliding along the face (or along the wall, vertically), its
sign smoothed by tanh over a sliding speed (EXACT_SLIP in the law the rule judges, the wider
V_SLIP in the searches' fixed steps). A gripper's lateral give C_g is in series with every side:
k = k_c / (1 + k_c C_g tan² α).

Each load is judged against the task's limits (`LoadLimits`): in contact mode every side's
normal force against N_max and the moment against τz; in lateral mode Fx, Fy, τz.

The contact is a potential in the output Δ = J_H(θ0) q, so it enters the robot as J_H(θ0)ᵀ w
(virtual work). That keeps the contacted arm's energy exact: below the chamfer, with z held,
nothing but the joint damping and the walls' Hunt–Crossley damping changes it, which is what
bounds every later load (`models.wall_bound`).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.compiled import Columns, Direct, compiled
from models.errors import InputError, SimulationError
from models.lagrangian import SYMBOLIC
from models.peg_hole import MisalignedPeg, corner_excursion
from models.processes import forked_map
from models.scara import N_NUMBERS, ScaraModel, arm_of, robot_numbers, unpack_numbers
from models.simulation import state_scale

V_SLIP = 1e-4          # m/s: the sliding speed over which the friction force changes sign in
                       # the searches' and the optimiser's law (their fixed steps need it wide)
EXACT_SLIP = 1e-7      # m/s: the same in the exact law that the safety rule judges: Coulomb's
                       # sign to 1e-3 of μN above 0.4 µm/s (below 0.1 mm/s of sliding the wide
                       # one leaves friction at tanh(v / V_SLIP) of μN: a slow plan would pass
                       # on friction it does not have; the verdicts agree at 1e-6 and 1e-7)
EDGE_RADIUS = 5e-7     # m of z over which the chamfer's lower edge is rounded into the wall
CONTACT_RELTOL = 1e-9  # the exact simulation's relative tolerance on scaled states
CONTACT_METHOD = "adams"  # Adams-Moulton with Newton iterations: the arm in contact rings at
                          # 709 Hz and is not stiff at the steps that mode needs; Adams' higher
                          # orders take half BDF's steps, as accurate (MODEL.md §11)
SIDES = ("x+", "x-", "y+", "y-")   # (direction, σ): σ = + toward the misalignment
_SIDE_AXES = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))


@dataclass(frozen=True)
class ContactLaw:
    stiffness: float   # k_c, N/m (vertical force per metre of penetration)
    damping: float     # c_c, s/m (Hunt–Crossley: λ = k_c p (1 + c_c ṗ))
    friction: float    # μ, Coulomb along the chamfer face and the wall

    def __post_init__(self) -> None:
        if not self.stiffness > 0.0:
            raise InputError(f"task.contact.stiffness_N_m: must be positive, got {self.stiffness:g}")
        if self.damping < 0.0:
            raise InputError(f"task.contact.damping_s_m: must not be negative, got {self.damping:g}")
        if self.friction < 0.0:
            raise InputError(f"task.loads.mu: must not be negative, got {self.friction:g}")


@dataclass(frozen=True)
class LoadLimits:
    """What the parts may take (SPEC §2), in the task's load mode: `contact`, every side's
    normal force ≤ N_max and |τz| ≤ τz,max; `lateral`, |Fx|, |Fy|, |τz| on the hand within
    their allowable values."""

    mode: str
    Fx: float
    Fy: float
    tau_z: float
    normal_max: float

    def ratio(self, w: np.ndarray, normal: np.ndarray, mode: str | None = None) -> np.ndarray:
        """The largest load / allowable at each sample: w (n, 3) on the hand, normal (n, 4)
        per side."""
        mode = mode or self.mode
        moment = np.abs(w[:, 2]) / self.tau_z
        if mode == "contact":
            return np.maximum(moment, normal.max(axis=1) / self.normal_max)
        return np.maximum(moment, np.maximum(np.abs(w[:, 0]) / self.Fx, np.abs(w[:, 1]) / self.Fy))


def _pos(x, eps):
    """max(x, 0) smoothed over ε: (x + √(x² + ε²))/2."""
    return 0.5 * (x + ca.sqrt(x * x + eps * eps))


@dataclass(frozen=True)
class Outputs:
    """Where each quantity sits in the contact law's output vector."""

    w = slice(0, 3)              # load on the hand [Fx, Fy, τz] in {H}
    reaction = 3                 # vertical reaction on the insertion axis
    normal = slice(4, 8)         # per side, the force normal to the face or wall
    lateral = slice(8, 12)       # per side, the lateral force on the peg (toward the centre)
    vertical = slice(12, 16)     # per side, the vertical force on the peg
    overhang = slice(16, 20)     # per side, o: the peg's edge past the hole's, m
    penetration = slice(20, 24)  # per side, p (vertical-equivalent), m
    size = 24


# The contact law's numbers, one vector per case: what makes a case is data, so one Function
# (and one compiled library) serves every case, task and contact law.
PARAMETERS = ("dx", "dy", "dtheta", "sx", "sy", "stheta", "tan_alpha", "peg_width",
              "clearance", "chamfer_end", "corner_stiffness", "damping", "friction", "smooth",
              "slip")
EXACT = 1e-30   # m: the smoothing width of the exact law (finite, so that derivatives are)


def law_parameters(peg: MisalignedPeg, law: ContactLaw, gripper: float = 0.0,
                   smooth: float | None = None, slip: float = V_SLIP) -> np.ndarray:
    """The parameter vector (PARAMETERS) of a case under a contact law (the case's own, and
    its arm's gripper, where it comes with them); `smooth` = ε (m) for an optimiser, None
    for the exact kinks; `slip`, the sliding speed over which the friction changes sign
    (EXACT_SLIP for the law the safety rule judges), m/s."""
    law = peg.contact or law           # the part's own, where it comes with one
    if peg.robot is not None:
        gripper = peg.robot.gripper_compliance
    tan_a = peg.tan_alpha
    corner = law.stiffness / (1.0 + law.stiffness * gripper * tan_a**2) / 2.0
    return np.r_[peg.misalignment, peg.signs, tan_a, peg.peg_width, peg.clearance,
                 peg.chamfer_end, corner, law.damping, law.friction,
                 EXACT if smooth is None else smooth, slip]


def _law() -> dict[str, ca.Function]:
    """loads(Δ, Δ̇, [z, ż], p) and the walls' energy(Δ, p) of the module docstring.

    Each side's edge touches the face or wall at its two end corners, which reach σ e − c
    ± u(ψ) past the hole's side (the leading one is SPEC §7's excursion) and share the side's
    stiffness: through alignment (ψ = 0) both carry the load and the moment passes through
    zero smoothly; rotated, the leading one alone does (the paper's 4-point contact). Every
    max and min is smoothed over ε = p.smooth; at EXACT it is the exact law. The
    Hunt–Crossley factor (1 + c_c ṗ) is not clipped at 0: that would need the peg to leave a
    face at 1/c_c = 5 m/s."""
    delta, delta_rate = ca.SX.sym("delta", 3), ca.SX.sym("delta_rate", 3)
    u, p = ca.SX.sym("u", 2), ca.SX.sym("p", len(PARAMETERS))
    z, zdot = u[0], u[1]
    d, s = p[0:3], p[3:6]
    tan_a, b, clearance, h_c, k, c_c, mu, eps, v_slip = (p[i] for i in range(6, 15))
    cos_a = 1.0 / ca.sqrt(1.0 + tan_a**2)
    sin_a = tan_a * cos_a
    excursion = corner_excursion(d[2] - s[2] * delta[2], b, tan_a)   # odd and C¹ in ψ
    z_face = z - _pos(z - h_c, eps)               # min(z, h_c)
    # the face's share across the rounded edge: 1 above h_c − EDGE_RADIUS, 0 below h_c
    on_face = (_pos(h_c - z, eps) - _pos(h_c - EDGE_RADIUS - z, eps)) / EDGE_RADIUS

    w = ca.SX.zeros(3)
    normal, lateral, vertical, overhang, penetration, energy = [], [], [], [], [], 0
    for j, sigma in _SIDE_AXES:
        e = d[j] - s[j] * delta[j]
        # on the face the corners slide down it at −σ ė cos α + ż sin α; on the wall along z
        slide = sigma * s[j] * delta_rate[j] * cos_a + zdot * sin_a
        side_lam, side_p = 0, []
        for corner in (1.0, -1.0):
            o = sigma * e - clearance + corner * excursion
            grad = ca.gradient(o, delta)
            pen = z_face - h_c + o * tan_a
            pen_rate = on_face * zdot + tan_a * ca.dot(grad, delta_rate)
            lam = k * _pos(pen, eps) * (1.0 + c_c * pen_rate)
            w -= lam * tan_a * grad
            side_lam += lam
            side_p.append(pen)
            energy += 0.5 * k * (_pos(o, eps) * tan_a) ** 2
        push = side_lam * tan_a                   # the side's lateral force, normal part
        face = mu * on_face * side_lam * ca.tanh(slide / v_slip)
        wall = mu * (1.0 - on_face) * push * ca.tanh(zdot / v_slip)
        w[j] -= sigma * s[j] * face
        normal.append(on_face * side_lam / cos_a + (1.0 - on_face) * push)
        lateral.append(push - face)
        vertical.append(on_face * side_lam + face * tan_a + wall)
        overhang.append(sigma * e - clearance + ca.fabs(excursion))
        penetration.append(ca.fmax(*side_p))
    out = ca.vertcat(w, sum(vertical), *normal, *lateral, *vertical, *overhang, *penetration)
    return {"loads": ca.Function("contact_loads", [delta, delta_rate, u, p], [out],
                                 ["delta", "delta_rate", "u", "p"], ["loads"]),
            "wall_energy": ca.Function("wall_energy", [delta, p], [energy],
                                       ["delta", "p"], ["energy"])}


LAW = _law()


def contact_loads(peg: MisalignedPeg, law: ContactLaw, smooth: float | None = None,
                  gripper: float = 0.0) -> ca.Function:
    """loads(Δ, Δ̇, [z, ż]) -> the outputs of `Outputs` for one case, at the hand's
    deflection Δ (`LAW["loads"]` with the case's numbers)."""
    delta, delta_rate, u = ca.SX.sym("delta", 3), ca.SX.sym("delta_rate", 3), ca.SX.sym("u", 2)
    p = law_parameters(peg, law, gripper, smooth)
    return ca.Function(f"contact_loads_{function_name(peg.name)}", [delta, delta_rate, u],
                       [LAW["loads"](delta, delta_rate, u, p)], ["delta", "delta_rate", "u"],
                       ["loads"])


def wall_energy(peg: MisalignedPeg, law: ContactLaw, gripper: float = 0.0) -> ca.Function:
    """The walls' potential energy Σ ½ k (o₊ tan α)² over every corner at the hand's
    deflection Δ, J: what the contact stores once the peg is below the chamfer."""
    delta = ca.SX.sym("delta", 3)
    return ca.Function(f"wall_energy_{function_name(peg.name)}", [delta],
                       [LAW["wall_energy"](delta, law_parameters(peg, law, gripper))])


@dataclass(frozen=True)
class ContactFunctions:
    """CasADi Functions of the robot in the hole (`exact_functions`): u = [z, ż] the
    commanded insertion, p a case's law parameters, r the robot's numbers; `forces_at` and
    `energy_at` evaluate forces and energy at every sample of a simulation at once, on numpy
    memory."""

    ode: ca.Function
    forces: ca.Function
    energy: ca.Function
    forces_at: Columns
    energy_at: Columns


@functools.cache
def exact_functions(linear: bool = False) -> ContactFunctions:
    """The robot in the hole for any robot and any case, compiled once (`models.compiled`):

        ode(x, u, p, r) -> ẋ,  forces(x, u, p, r) -> the outputs of `Outputs`,
        energy(x, p, r) -> the arm's kinetic and spring energy plus the walls' potential,

    with p = `law_parameters` of the case and r = `models.scara.robot_numbers` of the robot. The robot
    is `ScaraModel.ode_contact` (the nonlinear arm, the contact acting through J_H(θ0)ᵀ) or,
    `linear`, `ode_linear`; the library holds the ode's Jacobian for CVODES."""
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    p, r = ca.SX.sym("p", len(PARAMETERS)), ca.SX.sym("r", N_NUMBERS)
    theta0, P, K, C, J0, M0 = unpack_numbers(r)
    q, dq = x[:3], x[3:]
    out = LAW["loads"](J0 @ q, J0 @ dq, u, p)
    spring = J0.T @ out[Outputs.w] - K @ q - C @ dq
    if linear:
        ddq = ca.solve(M0, spring)
        arm = 0.5 * ca.dot(dq, M0 @ dq) + 0.5 * ca.dot(q, K @ q)
    else:
        theta = theta0 + q
        ddq = ca.solve(SYMBOLIC["mass_matrix"](theta, P), spring - SYMBOLIC["coriolis"](theta, dq, P))
        arm = SYMBOLIC["kinetic_energy"](theta, dq, P) + 0.5 * ca.dot(q, K @ q)
    tag = "linear" if linear else "nonlinear"
    ode = ca.Function(f"contact_ode_{tag}", [x, u, p, r], [ca.vertcat(dq, ddq)],
                      ["x", "u", "p", "r"], ["xdot"])
    forces = ca.Function(f"contact_forces_{tag}", [x, u, p, r], [out], ["x", "u", "p", "r"],
                         ["forces"])
    energy = ca.Function(f"contact_energy_{tag}", [x, p, r],
                         [arm + LAW["wall_energy"](J0 @ q, p)], ["x", "p", "r"], ["E"])
    loaded = compiled([ode, forces, energy], f"contact_exact_{tag}",
                      derived=lambda: [ode.jacobian()])
    return ContactFunctions(*loaded[:3],
                            forces_at=Columns(forces, shared=[2, 3], compile_as=forces.name()),
                            energy_at=Columns(energy, shared=[1, 2], compile_as=energy.name()))


@dataclass
class ContactResponse:
    """One case driven by a commanded z(t) through the compliant contact of the whole hole."""

    case: MisalignedPeg
    t: np.ndarray
    z: np.ndarray
    x: np.ndarray | None     # robot states (n, 6); None (as every other None here) in a
                             # lean response, which holds what a verdict reads
    w: np.ndarray            # hand load [Fx, Fy, τz] in {H} (n, 3)
    reaction: np.ndarray | None  # vertical reaction on the insertion axis (n,)
    normal: np.ndarray       # per side (SIDES), the force normal to the face or wall (n, 4)
    lateral: np.ndarray | None      # per side, the lateral force on the peg (n, 4)
    vertical: np.ndarray | None     # per side, the vertical force on the peg (n, 4)
    overhang: np.ndarray | None     # per side, the peg's edge past the hole's, m (n, 4)
    penetration: np.ndarray | None  # per side, the vertical-equivalent penetration, m (n, 4)
    energy: np.ndarray       # the arm's energy plus the walls' potential, J (n,)
    limits: LoadLimits
    hand_jacobian: np.ndarray  # J_H(θ0), for the deflections

    @property
    def deflection(self) -> np.ndarray:
        """The hand's deflection Δ = J_H(θ0) q = [Δx, Δy, Δθz] (Eqs. 8–9), (n, 3)."""
        return self.x[:, :3] @ self.hand_jacobian.T

    @property
    def in_hole(self) -> float:
        """The first time the peg is below the chamfer's lower edge (z ≥ h_c), or nan."""
        below = np.flatnonzero(self.z >= self.case.chamfer_end)
        return float(self.t[below[0]]) if below.size else np.nan

    @property
    def load_ratio(self) -> np.ndarray:
        """The largest load / allowable at each sample, in the task's load mode (n,)."""
        return self.limits.ratio(self.w, self.normal)

    def peak_ratio_by_mode(self) -> dict[str, float]:
        return {m: float(self.limits.ratio(self.w, self.normal, m).max())
                for m in ("contact", "lateral")}

    @property
    def peak_ratio(self) -> float:
        return float(self.load_ratio.max())

    @property
    def peak_time(self) -> float:
        return float(self.t[int(np.argmax(self.load_ratio))])

    @property
    def peak_load(self) -> np.ndarray:
        """The largest |Fx|, |Fy|, |τz| on the hand."""
        return np.abs(self.w).max(axis=0)

    @property
    def peak_normal(self) -> np.ndarray:
        """Per side, the largest normal force, N."""
        return self.normal.max(axis=0)

    @property
    def peak_reaction(self) -> float:
        return float(self.reaction.max())

    @property
    def far_side_peak(self) -> dict[str, float]:
        """The largest normal force on the sides opposite the misalignment (x−, y−), N:
        the contact a hand that swings past alignment meets."""
        return {side: float(self.normal[:, i].max()) for i, side in enumerate(SIDES)
                if side.endswith("-")}

    def overshoot(self, in_hole: bool = False) -> dict[str, float]:
        """Largest travel past alignment, s_j Δ_j − d_j ≥ 0, per direction (x, y, θ); with
        `in_hole`, only below the chamfer (where the walls bound it)."""
        keep = self.z >= self.case.chamfer_end if in_hole else np.ones(len(self.t), bool)
        past = (self.case.signs * self.deflection - self.case.misalignment)[keep]
        return {name: float(max(0.0, past[:, j].max())) if past.size else 0.0
                for j, name in enumerate(("x", "y", "theta"))}

    @property
    def wall_penetration(self) -> float:
        """The deepest lateral penetration of any wall, m (0: never touched)."""
        wall = self.z >= self.case.chamfer_end
        return float(max(self.overhang[wall].max(), 0.0)) if wall.any() else 0.0


def simulate_contact(model: ScaraModel, cases: list[MisalignedPeg], law: ContactLaw,
                     limits: LoadLimits, t: np.ndarray, z: np.ndarray, settle: float = 0.0,
                     report_dt: float | None = None, linear: bool = False,
                     reltol: float = CONTACT_RELTOL, until: float | None = None,
                     workers: int = 1, method: str = CONTACT_METHOD) -> list[ContactResponse]:
    """Every case under the commanded insertion z (samples at t, linear in between, held
    after the last), the robot at rest at θ0 at t[0], over the profile and `settle` seconds
    after it (or `until` that time, if given), reported every `report_dt` (default: a tenth
    of the sample spacing, at most 2 µs); the cases share `workers` processes.

    Each case is integrated on its own by CVODES (Adams-Moulton, `CONTACT_METHOD`, or
    `method`: "bdf" for a second judgement) with the
    profile inside the right-hand side as a linear interpolant, so nothing restarts at the
    samples. The law is continuous (a corner's force starts from zero, the moment passes
    through alignment linearly, the edge is rounded): its switches are kinks, which the
    error control resolves by shortening its steps across them to the tolerance."""
    return simulate_contacts(model, cases, law, limits, [(t, z, until)], settle, report_dt,
                             linear, reltol, workers, method=method)[0]


def simulate_contacts(model: ScaraModel, cases: list[MisalignedPeg], law: ContactLaw,
                      limits: LoadLimits,
                      profiles: list[tuple[np.ndarray, np.ndarray, float | None]],
                      settle: float = 0.0, report_dt: float | None = None, linear: bool = False,
                      reltol: float = CONTACT_RELTOL, workers: int = 1,
                      read_until: list[float] | None = None, later_dt: float | None = None,
                      lean: bool = False, method: str = CONTACT_METHOD
                      ) -> list[list[ContactResponse]]:
    """`simulate_contact` of several profiles (t, z, until), every case of each: the
    profiles' cases share the `workers` processes at once, in order, so that no process
    waits for another profile's last case. The numbers are each case's alone (every case is
    integrated on its own). With `read_until` and `later_dt`, profile k is reported every
    `report_dt` until read_until[k] and every `later_dt` after it (the integration is the
    same: only what is read of it). `lean`: each response holds only what a verdict reads
    (`_ProfileRun.response`)."""
    read_until = read_until or [None] * len(profiles)
    runs = [_ProfileRun(model, law, limits, np.asarray(t, float), np.asarray(z, float), settle,
                        report_dt, linear, reltol, until, fine, later_dt, method)
            for (t, z, until), fine in zip(profiles, read_until)]
    jobs = [(k, c) for k, _ in enumerate(runs) for c in cases]
    out: list[list[ContactResponse | None]] = [[None] * len(cases) for _ in runs]
    # the cases are independent: each integrated on its own, in a forked process where
    # there are several (they inherit the runs), which sends back the states only (a fifth
    # of the outputs computed from them), the loads evaluated here as the states arrive
    _FORKED["runs"] = runs
    try:
        for i, x in enumerate(forked_map(_states_of, jobs, workers)):
            k, c = jobs[i]
            out[k][i % len(cases)] = runs[k].response(c, x, lean)
    finally:
        _FORKED.clear()
    return out  # type: ignore[return-value]


def _states(runs: list[_ProfileRun], k: int, case: MisalignedPeg) -> np.ndarray:
    """Profile k's states for the case; a failure says which profile (`SimulationError.profile`,
    its index), so that a caller can name it."""
    try:
        return runs[k].states(case)
    except SimulationError as exc:
        exc.profile = k
        raise


class _ProfileRun:
    """One commanded profile's exact simulation, case by case (`simulate_contact`)."""

    def __init__(self, model: ScaraModel, law: ContactLaw, limits: LoadLimits, t: np.ndarray,
                 z: np.ndarray, settle: float, report_dt: float | None, linear: bool,
                 reltol: float, until: float | None, read_until: float | None = None,
                 later_dt: float | None = None, method: str = CONTACT_METHOD):
        self.model, self.law, self.limits, self.reltol = model, law, limits, reltol
        self.method = method
        end = t[-1] + settle if until is None else float(until)
        spacing = float(np.min(np.diff(t))) if len(t) > 1 else end
        dt = report_dt or min(spacing / 10.0, 2e-6)
        fine = end if read_until is None or later_dt is None else min(float(read_until), end)
        self.grid = np.unique(np.r_[np.arange(t[0], fine, dt),
                                    np.arange(fine, end, later_dt or dt),
                                    t[(t > t[0]) & (t < end)], end])
        self.knots, self.values = np.r_[t, max(end, t[-1]) + 1.0], np.r_[z, z[-1]]
        self.f = exact_functions(linear)
        self.zs = np.interp(self.grid, self.knots, self.values)
        self.zdots = _slopes(self.knots, self.values, self.grid)
        profile = ca.interpolant("z", "linear", [self.knots], self.values)
        self.tau, self.X = ca.MX.sym("t"), ca.MX.sym("x", 6)
        zt = profile(self.tau)
        self.u = ca.vertcat(zt, ca.jacobian(zt, self.tau))

    def states(self, c: MisalignedPeg) -> np.ndarray:
        """The case's robot states on the grid, by CVODES (its own arm, `arm_of`)."""
        arm = arm_of(c, self.model)
        grid, S = self.grid, ca.DM(state_scale(arm))
        p = law_parameters(c, self.law, self.model.robot.gripper_compliance, slip=EXACT_SLIP)
        dae = {"t": self.tau, "x": self.X,
               "ode": self.f.ode(S * self.X, self.u, ca.DM(p), ca.DM(robot_numbers(arm))) / S}
        options = {"reltol": self.reltol, "abstol": 1e-13 * self.reltol / 1e-11,
                   "max_num_steps": 10**7, "linear_multistep_method": self.method}
        sim = ca.integrator(f"contact_{function_name(c.name)}", "cvodes", dae, grid[0],
                            list(grid[1:]), options)
        x0 = ca.MX.sym("x0", 6)
        # called on numpy memory: the states of every report time (six per 2 µs) would
        # otherwise pass through a DM, a tenth of the case's simulation
        run = Direct(ca.Function(f"contact_{function_name(c.name)}_states", [x0],
                                 [sim(x0=x0)["xf"]]))
        try:
            xf = run(np.zeros(6))[0]
        except RuntimeError as exc:
            raise SimulationError(f"the contact simulation of case {c.name} failed "
                                  f"({integrator_reason(exc)})") from None
        x = np.empty((len(grid), 6))
        x[0] = 0.0
        np.multiply(xf.T, np.asarray(S).ravel(), out=x[1:])
        return x

    def response(self, c: MisalignedPeg, x: np.ndarray, lean: bool = False) -> ContactResponse:
        """The case's loads and energy from its states; `lean`: only what a verdict reads
        (the loads on the hand, the normal forces, the energy), a third of the memory of a
        slow profile's seconds of samples."""
        arm = arm_of(c, self.model)
        r = robot_numbers(arm)
        p = law_parameters(c, self.law, self.model.robot.gripper_compliance, slip=EXACT_SLIP)
        F = self.f.forces_at(x, np.column_stack([self.zs, self.zdots]), p, r)[0]
        E = self.f.energy_at(x, p, r)[0].ravel()
        if lean:
            return ContactResponse(
                case=c, t=self.grid, z=self.zs, x=None, w=F[:, Outputs.w].copy(),
                reaction=None, normal=F[:, Outputs.normal].copy(), lateral=None,
                vertical=None, overhang=None, penetration=None, energy=E, limits=self.limits,
                hand_jacobian=np.asarray(arm.J0))
        return ContactResponse(
            case=c, t=self.grid, z=self.zs, x=x, w=F[:, Outputs.w],
            reaction=F[:, Outputs.reaction], normal=F[:, Outputs.normal],
            lateral=F[:, Outputs.lateral], vertical=F[:, Outputs.vertical],
            overhang=F[:, Outputs.overhang], penetration=F[:, Outputs.penetration], energy=E,
            limits=self.limits, hand_jacobian=np.asarray(arm.J0))


_FORKED: dict = {}


def function_name(name: str) -> str:
    """A case's name as CasADi takes it in a Function's name (letters, digits and single
    underscores): "f+-" -> "f_p_m", "a@corner" -> "a_corner"."""
    text = name.replace("+", "_p_").replace("-", "_m_")
    return "_".join(part for part in re.split(r"[^A-Za-z0-9]+", text) if part) or "case"


def integrator_reason(exc: RuntimeError) -> str:
    """CasADi's several-line integrator error as its flag ("CVode returned CV_TOO_MUCH_WORK"),
    else its last line."""
    text = str(exc)
    found = re.search(r'CVode returned "(\w+)"', text)
    if found:
        return f"CVODES returned {found.group(1)}"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def _states_of(job: tuple[int, MisalignedPeg]) -> np.ndarray:
    return _states(_FORKED["runs"], *job)


def _slopes(knots: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The piecewise-constant slope of the linear interpolant at t (right-continuous)."""
    slope = np.diff(values) / np.diff(knots)
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(slope) - 1)
    return slope[k]
