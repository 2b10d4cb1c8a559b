"""Compliant SCARA dynamics (Eqs. 5–9, Appendix A) of one robot, as CasADi Functions.

M(θ), V(θ, θ̇) and J_H(θ) come from `models.lagrangian` (the kinetic energy, differentiated
once for any robot of this shape); here they are combined with a robot's numbers into the
equations of motion about its set-point, so a second robot is a new parameter file, not new
code.

States are deflections from the servo set-point, x = [q, q̇] with q = θ − θ0: the deflections
are micro-radians while θ is of order one, and integrating q keeps the tolerances meaningful.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from models.compiled import compiled
from models.lagrangian import INERTIAL, SYMBOLIC
from models.robot import RobotParameters, inertial_vector

# The robot as numbers a problem built once for many robots (a sweep) takes as parameters.
# For a SCARA M(θ) = A + B cos θ2 exactly (its links couple only through the elbow angle), so
# the inertial parameters reduce to A and B, and the hand's kinematics needs only a1, a2:
# m = [A (upper triangle, 6), B (6), k (3), C (upper triangle, 6), a1, a2, θ0 (3),
#      J0 = J_H(θ0) (row-major, 9), M0 = M(θ0) (upper triangle, 6)].
N_DYNAMIC = 41


def _symmetric(v: ca.SX) -> ca.SX:
    return ca.vertcat(ca.horzcat(v[0], v[1], v[2]), ca.horzcat(v[1], v[3], v[4]),
                      ca.horzcat(v[2], v[4], v[5]))


def _upper(M: np.ndarray) -> np.ndarray:
    return M[np.triu_indices(3)]


def hand_jacobian_at_rest(m: ca.SX) -> ca.SX:
    """J0 = J_H(θ0) from the dynamic parameters m (its row-major block)."""
    return ca.reshape(m[26:35], 3, 3).T


def _parametric() -> dict[str, ca.Function]:
    """The implicit dynamics with the robot's numbers m as an input (same equations as
    `ScaraModel.implicit` / `implicit_linear`): cheap per evaluation, since every product
    of inertial parameters is folded into A and B before the problem sees them."""
    x, xdot, w = ca.SX.sym("x", 6), ca.SX.sym("xdot", 6), ca.SX.sym("w", 3)
    m = ca.SX.sym("m", N_DYNAMIC)
    A, B = _symmetric(m[0:6]), _symmetric(m[6:12])
    K, C = ca.diag(m[12:15]), _symmetric(m[15:21])
    theta0, J0 = m[23:26], hand_jacobian_at_rest(m)
    kinematic = ca.vertcat(0.0, 0.0, 0.0, m[21], m[22], 0.0, 0.0, 0.0, 0.0, 0.0)
    q, dq = x[:3], x[3:]
    theta = ca.SX.sym("theta", 3)
    dtheta = ca.SX.sym("dtheta", 3)
    M_of = A + B * ca.cos(theta[1])
    kinetic = 0.5 * ca.dot(dtheta, M_of @ dtheta)
    V_of = ca.jtimes(M_of @ dtheta, theta, dtheta) - ca.gradient(kinetic, theta)
    inertia = ca.Function("inertia", [theta, dtheta, m], [M_of, V_of])
    M, V = inertia(theta0 + q, dq, m)
    tau = SYMBOLIC["hand_jacobian"](theta0 + q, kinematic).T @ w
    exact = ca.vertcat(xdot[:3] - dq, M @ xdot[3:] - (tau - V - K @ q - C @ dq))
    M0 = _symmetric(m[35:41])
    linear = ca.vertcat(xdot[:3] - dq, M0 @ xdot[3:] - (J0.T @ w - K @ q - C @ dq))
    return {
        "implicit": ca.Function("implicit_m", [x, xdot, w, m], [exact],
                                ["x", "xdot", "w", "m"], ["residual"]),
        "implicit_linear": ca.Function("implicit_linear_m", [x, xdot, w, m], [linear],
                                       ["x", "xdot", "w", "m"], ["residual"]),
    }


PARAMETRIC = _parametric()


def dynamic_parameters(robot: RobotParameters) -> np.ndarray:
    """m of `PARAMETRIC`'s functions for a robot (A = M at θ2 = π/2, B = M(0) − A)."""
    P = inertial_vector(robot)
    A = np.array(SYMBOLIC["mass_matrix"]([0.0, np.pi / 2, 0.0], P))
    B = np.array(SYMBOLIC["mass_matrix"]([0.0, 0.0, 0.0], P)) - A
    J0 = np.array(SYMBOLIC["hand_jacobian"](robot.theta0, P))
    M0 = np.array(SYMBOLIC["mass_matrix"](robot.theta0, P))
    C = damping_matrix(robot, M0)
    return np.r_[_upper(A), _upper(B), robot.k, _upper(C), robot.a1, robot.a2, robot.theta0,
                 J0.ravel(), _upper(M0)]


def damping_matrix(robot: RobotParameters, M0: np.ndarray) -> np.ndarray:
    """C: the joint dampers diag(c) plus the modal damping of the ratios ζ_i, given per mode
    from the slowest: M0 Φ diag(2 ζ_i ω_i) Φᵀ M0 with the modes Φ of K φ = ω² M0 φ,
    mass-normalised (Φᵀ M0 Φ = I), at the set-point θ0. Each mode then decays like
    exp(−ζ_i ω_i t)."""
    from scipy.linalg import eigh

    C = np.diag(robot.c)
    zeta = np.asarray(robot.damping_ratio, float)
    if np.any(zeta > 0.0):
        omega2, Phi = eigh(np.diag(robot.k), M0)
        C = C + M0 @ Phi @ np.diag(2.0 * zeta * np.sqrt(omega2)) @ Phi.T @ M0
    return C


FUNCTIONS = ("ode", "ode_contact", "ode_linear", "implicit", "implicit_linear", "joint_torque",
             "deflection", "deflection_exact", "hand_jacobian", "energy", "energy_linear")


class ScaraModel:
    """The equations of motion of one robot about its set-point θ0, as CasADi Functions.

    `ode(x, w)`: ẋ for x = [q, q̇], w = [Fx, Fy, τz] in {H} (Eqs. 5–7 with joint damping),
    `ode_linear(x, w)`: the same linearised about θ0 (M0 q̈ + C q̇ + K q = J0ᵀ w),
    `ode_contact(x, w)`: the nonlinear robot under a load acting through J0ᵀ (the contact),
    `deflection(x)`: [Δx, Δy, Δθz, rates] = J_H(θ0) [q, q̇] (Eqs. 8–9),
    `deflection_exact(x)`: the exact hand displacement in {H}(θ0),
    `joint_torque(x, w)`: τ = J_H(θ)ᵀ w (Eq. 7 with τ_α = 0).
    """

    n_x = 6

    def __init__(self, robot: RobotParameters):
        self.robot = robot
        self.theta0 = np.array(robot.theta0)
        self.P = inertial_vector(robot)
        self.K = np.diag(robot.k)
        self.M0 = np.array(SYMBOLIC["mass_matrix"](self.theta0, self.P))
        self.C = damping_matrix(robot, self.M0)
        self.J0 = np.array(SYMBOLIC["hand_jacobian"](self.theta0, self.P))

    @functools.cached_property
    def _functions(self) -> dict[str, ca.Function]:
        """The CasADi Functions of the class docstring, built on first use: a model made for
        its numbers alone (one per sample of an uncertain robot) never builds them."""
        out: dict[str, ca.Function] = {}
        x = ca.SX.sym("x", 6)
        w = ca.SX.sym("w", 3)
        q, dq = x[:3], x[3:]
        theta = self.theta0 + q
        M = SYMBOLIC["mass_matrix"](theta, self.P)
        V = SYMBOLIC["coriolis"](theta, dq, self.P)
        J = SYMBOLIC["hand_jacobian"](theta, self.P)
        tau = J.T @ w
        ddq = ca.solve(M, tau - V - self.K @ q - self.C @ dq)
        out["ode"] = ca.Function("ode", [x, w], [ca.vertcat(dq, ddq)], ["x", "w"], ["xdot"])
        # A load that is the gradient of a potential in the output Δ = J0 q (the compliant
        # contact) does its virtual work through J0ᵀ: the arm's energy balance is then exact.
        ddq_contact = ca.solve(M, self.J0.T @ w - V - self.K @ q - self.C @ dq)
        out["ode_contact"] = ca.Function("ode_contact", [x, w],
                                         [ca.vertcat(dq, ddq_contact)], ["x", "w"], ["xdot"])
        rhs_lin = self.J0.T @ w - self.K @ q - self.C @ dq
        ddq_lin = ca.solve(ca.DM(self.M0), rhs_lin)
        out["ode_linear"] = ca.Function("ode_linear", [x, w], [ca.vertcat(dq, ddq_lin)],
                                        ["x", "w"], ["xdot"])
        # The same equations in implicit form F(x, ẋ, w) = 0, without M⁻¹: what collocation
        # needs, and far cheaper to differentiate twice than the explicit ẋ.
        xdot = ca.SX.sym("xdot", 6)
        out["implicit"] = ca.Function(
            "implicit", [x, xdot, w],
            [ca.vertcat(xdot[:3] - dq, M @ xdot[3:] - (tau - V - self.K @ q - self.C @ dq))],
            ["x", "xdot", "w"], ["residual"])
        out["implicit_linear"] = ca.Function(
            "implicit_linear", [x, xdot, w],
            [ca.vertcat(xdot[:3] - dq, self.M0 @ xdot[3:] - rhs_lin)],
            ["x", "xdot", "w"], ["residual"])
        out["joint_torque"] = ca.Function("joint_torque", [x, w], [tau], ["x", "w"], ["tau"])
        out["deflection"] = ca.Function("deflection", [x],
                                        [ca.vertcat(self.J0 @ q, self.J0 @ dq)], ["x"],
                                        ["delta"])
        pose = SYMBOLIC["hand_pose"](theta, self.P)
        pose0 = np.array(SYMBOLIC["hand_pose"](self.theta0, self.P)).ravel()
        axes0 = np.array(SYMBOLIC["hand_axes"](self.theta0))
        exact = ca.vertcat(axes0 @ (pose[:2] - pose0[:2]), -(pose[2] - pose0[2]))
        out["deflection_exact"] = ca.Function("deflection_exact", [x], [exact], ["x"],
                                              ["delta"])
        out["hand_jacobian"] = ca.Function("J_H", [x], [J], ["x"], ["J_H"])
        energy = SYMBOLIC["kinetic_energy"](theta, dq, self.P) + 0.5 * ca.dot(q, self.K @ q)
        out["energy"] = ca.Function("energy", [x], [energy], ["x"], ["E"])
        energy_linear = 0.5 * ca.dot(dq, self.M0 @ dq) + 0.5 * ca.dot(q, self.K @ q)
        out["energy_linear"] = ca.Function("energy_linear", [x], [energy_linear], ["x"],
                                           ["E"])
        return out

    def __getattr__(self, name: str) -> ca.Function:
        if name in FUNCTIONS:
            return self._functions[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def peg_deflection(self, delta: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The peg's deflection: the hand's Δ (…, 3) plus the gripper's lateral give under
        the load w (…, 3), C_g [Fx, Fy, 0] (a massless spring in series; 0 for a rigid
        gripper)."""
        C = self.robot.gripper_compliance
        if C == 0.0:
            return delta
        return delta + C * np.asarray(w, float) * np.array([1.0, 1.0, 0.0])

    def static_deflection(self, w: np.ndarray) -> np.ndarray:
        """Δ at rest under a constant load, linearised: J0 K⁻¹ J0ᵀ w."""
        return self.J0 @ np.linalg.solve(self.K, self.J0.T @ np.asarray(w, float))

    def natural_frequencies(self) -> np.ndarray:
        """ω of the undamped linearised modes, rad/s (K φ = ω² M0 φ)."""
        from scipy.linalg import eigh

        return np.sqrt(eigh(self.K, self.M0, eigvals_only=True))


@functools.lru_cache(maxsize=4096)
def model_for(robot: RobotParameters) -> ScaraModel:
    """A robot's model, built once per process while it recurs (cheap: its numbers; the
    Functions are built on first use)."""
    return ScaraModel(robot)


def arm_of(part, model: ScaraModel) -> ScaraModel:
    """The model of the arm that inserts `part` (a `models.peg_hole.MisalignedPeg`): its own
    robot's where it comes with one (an uncertain robot's values), else `model`."""
    robot = getattr(part, "robot", None)
    return model if robot is None or robot == model.robot else model_for(robot)


N_NUMBERS = 3 + len(INERTIAL) + 36   # θ0, P, then K, C, J_H(θ0), M(θ0)


def robot_numbers(model: ScaraModel) -> np.ndarray:
    """A robot as numbers for the compiled families: θ0, the inertial parameters P, then K,
    C, J_H(θ0) and M(θ0) column by column."""
    matrices = [np.asarray(A).ravel(order="F") for A in (model.K, model.C, model.J0, model.M0)]
    return np.concatenate([model.theta0, model.P, *matrices])


def unpack_numbers(r: ca.SX) -> tuple:
    """θ0, P, K, C, J0, M0 of `robot_numbers` as symbols."""
    n = 3 + len(INERTIAL)
    return (r[:3], r[3:n], *(ca.reshape(r[n + 9 * k:n + 9 * (k + 1)], 3, 3) for k in range(4)))


@functools.cache
def robot_ode(linear: bool = False) -> ca.Function:
    """ode(x, w, r) -> ẋ of `ScaraModel.ode` (or, `linear`, `ode_linear`) for any robot,
    r = `robot_numbers`: compiled once (`models.compiled`), its Jacobian in the library."""
    x, w, r = ca.SX.sym("x", 6), ca.SX.sym("w", 3), ca.SX.sym("r", N_NUMBERS)
    theta0, P, K, C, J0, M0 = unpack_numbers(r)
    q, dq = x[:3], x[3:]
    if linear:
        ddq = ca.solve(M0, J0.T @ w - K @ q - C @ dq)
    else:
        theta = theta0 + q
        J = SYMBOLIC["hand_jacobian"](theta, P)
        ddq = ca.solve(SYMBOLIC["mass_matrix"](theta, P),
                       J.T @ w - SYMBOLIC["coriolis"](theta, dq, P) - K @ q - C @ dq)
    tag = "linear" if linear else "nonlinear"
    ode = ca.Function(f"robot_ode_{tag}", [x, w, r], [ca.vertcat(dq, ddq)], ["x", "w", "r"],
                      ["xdot"])
    return compiled([ode], f"robot_ode_{tag}", derived=lambda: [ode.jacobian()])[0]
