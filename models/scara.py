"""Compliant SCARA dynamics (Eqs. 5–9, Appendix A), derived symbolically in CasADi.

The kinetic energy of the three links is written down once; M(θ) and V(θ, θ̇) follow from it
by automatic differentiation (Lagrange), J_H(θ) from the forward kinematics. All of these are
`casadi.Function`s of the joint variables *and* the inertial parameters, built once at import,
so a second robot is a new parameter file, not new code.

States are deflections from the servo set-point, x = [q, q̇] with q = θ − θ0: the deflections
are micro-radians while θ is of order one, and integrating q keeps the tolerances meaningful.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from models.robot import RobotParameters

INERTIAL = ("m1", "m2", "m3", "a1", "a2", "a1_star", "a2_star", "I1", "I2", "I3")


def _derive() -> dict[str, ca.Function]:
    theta = ca.SX.sym("theta", 3)
    dtheta = ca.SX.sym("dtheta", 3)
    P = ca.SX.sym("P", len(INERTIAL))
    m1, m2, m3, a1, a2, a1s, a2s, I1, I2, I3 = ca.vertsplit(P)
    t1, t2, t3 = ca.vertsplit(theta)
    t12 = t1 + t2
    phi = t1 + t2 + t3  # hand angle; θz = −φ (SPEC §1)

    # Positions of the link centres of mass and of the hand point (joint-3 axis).
    c1 = ca.vertcat(a1s * ca.cos(t1), a1s * ca.sin(t1))
    elbow = ca.vertcat(a1 * ca.cos(t1), a1 * ca.sin(t1))
    c2 = elbow + ca.vertcat(a2s * ca.cos(t12), a2s * ca.sin(t12))
    hand = elbow + ca.vertcat(a2 * ca.cos(t12), a2 * ca.sin(t12))

    def speed2(point: ca.SX) -> ca.SX:
        v = ca.jtimes(point, theta, dtheta)
        return ca.dot(v, v)

    kinetic = 0.5 * (m1 * speed2(c1) + I1 * dtheta[0] ** 2
                     + m2 * speed2(c2) + I2 * (dtheta[0] + dtheta[1]) ** 2
                     + m3 * speed2(hand) + I3 * ca.sum1(dtheta) ** 2)
    M = ca.simplify(ca.hessian(kinetic, dtheta)[0])
    # Lagrange: d/dt(∂T/∂θ̇) − ∂T/∂θ = M θ̈ + (∂(M θ̇)/∂θ) θ̇ − ∂T/∂θ
    V = ca.simplify(ca.jtimes(M @ dtheta, theta, dtheta) - ca.gradient(kinetic, theta))

    # {H}: x_H = (cos φ, sin φ), y_H = (sin φ, −cos φ); rows 1–2 of J_H project ∂p/∂θ on them.
    x_h = ca.vertcat(ca.cos(phi), ca.sin(phi))
    y_h = ca.vertcat(ca.sin(phi), -ca.cos(phi))
    dp = ca.jacobian(hand, theta)
    J_H = ca.simplify(ca.vertcat(x_h.T @ dp, y_h.T @ dp, -ca.jacobian(phi, theta)))

    return {
        "mass_matrix": ca.Function("mass_matrix", [theta, P], [M], ["theta", "P"], ["M"]),
        "coriolis": ca.Function("coriolis", [theta, dtheta, P], [V],
                                ["theta", "dtheta", "P"], ["V"]),
        "kinetic_energy": ca.Function("kinetic_energy", [theta, dtheta, P], [kinetic]),
        "hand_jacobian": ca.Function("hand_jacobian", [theta, P], [J_H], ["theta", "P"], ["J_H"]),
        "hand_pose": ca.Function("hand_pose", [theta, P], [ca.vertcat(hand, phi)],
                                 ["theta", "P"], ["pose"]),
        "hand_axes": ca.Function("hand_axes", [theta], [ca.horzcat(x_h, y_h).T]),
    }


SYMBOLIC = _derive()


def inertial_vector(robot: RobotParameters) -> np.ndarray:
    return np.array([getattr(robot, name) for name in INERTIAL])


# The robot as numbers a problem built once for many robots (a sweep) takes as parameters.
# For a SCARA M(θ) = A + B cos θ2 exactly (its links couple only through the elbow angle), so
# the inertial parameters reduce to A and B, and the hand's kinematics needs only a1, a2:
# m = [A (upper triangle, 6), B (6), k (3), c (3), a1, a2, θ0 (3), J0 = J_H(θ0) (row-major, 9),
#      M0 = M(θ0) (upper triangle, 6)].
N_DYNAMIC = 38


def _symmetric(v: ca.SX) -> ca.SX:
    return ca.vertcat(ca.horzcat(v[0], v[1], v[2]), ca.horzcat(v[1], v[3], v[4]),
                      ca.horzcat(v[2], v[4], v[5]))


def _upper(M: np.ndarray) -> np.ndarray:
    return M[np.triu_indices(3)]


def hand_jacobian_at_rest(m: ca.SX) -> ca.SX:
    """J0 = J_H(θ0) from the dynamic parameters m (its row-major block)."""
    return ca.reshape(m[23:32], 3, 3).T


def _parametric() -> dict[str, ca.Function]:
    """The implicit dynamics with the robot's numbers m as an input (same equations as
    `ScaraModel.implicit` / `implicit_linear`): cheap per evaluation, since every product
    of inertial parameters is folded into A and B before the problem sees them."""
    x, xdot, w = ca.SX.sym("x", 6), ca.SX.sym("xdot", 6), ca.SX.sym("w", 3)
    m = ca.SX.sym("m", N_DYNAMIC)
    A, B = _symmetric(m[0:6]), _symmetric(m[6:12])
    K, C = ca.diag(m[12:15]), ca.diag(m[15:18])
    theta0, J0 = m[20:23], hand_jacobian_at_rest(m)
    kinematic = ca.vertcat(0.0, 0.0, 0.0, m[18], m[19], 0.0, 0.0, 0.0, 0.0, 0.0)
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
    M0 = _symmetric(m[32:38])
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
    return np.r_[_upper(A), _upper(B), robot.k, robot.c, robot.a1, robot.a2, robot.theta0,
                 J0.ravel(), _upper(M0)]


def mass_matrix_numeric(robot: RobotParameters, theta2: float) -> np.ndarray:
    """M(θ) of a robot at θ2 (M does not depend on θ1, θ3)."""
    return np.array(SYMBOLIC["mass_matrix"]([0.0, theta2, 0.0], inertial_vector(robot)))


class ScaraModel:
    """The equations of motion of one robot about its set-point θ0, as CasADi Functions.

    `ode(x, w)`: ẋ for x = [q, q̇], w = [Fx, Fy, τz] in {H} (Eqs. 5–7 with joint damping),
    `ode_linear(x, w)`: the same linearised about θ0 (M0 q̈ + C q̇ + K q = J0ᵀ w),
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
        self.C = np.diag(robot.c)
        self.M0 = np.array(SYMBOLIC["mass_matrix"](self.theta0, self.P))
        self.J0 = np.array(SYMBOLIC["hand_jacobian"](self.theta0, self.P))

        x = ca.SX.sym("x", 6)
        w = ca.SX.sym("w", 3)
        q, dq = x[:3], x[3:]
        theta = self.theta0 + q
        M = SYMBOLIC["mass_matrix"](theta, self.P)
        V = SYMBOLIC["coriolis"](theta, dq, self.P)
        J = SYMBOLIC["hand_jacobian"](theta, self.P)
        tau = J.T @ w
        ddq = ca.solve(M, tau - V - self.K @ q - self.C @ dq)
        self.ode = ca.Function("ode", [x, w], [ca.vertcat(dq, ddq)], ["x", "w"], ["xdot"])
        rhs_lin = self.J0.T @ w - self.K @ q - self.C @ dq
        ddq_lin = ca.solve(ca.DM(self.M0), rhs_lin)
        self.ode_linear = ca.Function("ode_linear", [x, w], [ca.vertcat(dq, ddq_lin)],
                                      ["x", "w"], ["xdot"])
        # The same equations in implicit form F(x, ẋ, w) = 0, without M⁻¹: what collocation
        # needs, and far cheaper to differentiate twice than the explicit ẋ.
        xdot = ca.SX.sym("xdot", 6)
        self.implicit = ca.Function(
            "implicit", [x, xdot, w],
            [ca.vertcat(xdot[:3] - dq, M @ xdot[3:] - (tau - V - self.K @ q - self.C @ dq))],
            ["x", "xdot", "w"], ["residual"])
        self.implicit_linear = ca.Function(
            "implicit_linear", [x, xdot, w],
            [ca.vertcat(xdot[:3] - dq, self.M0 @ xdot[3:] - rhs_lin)],
            ["x", "xdot", "w"], ["residual"])
        self.joint_torque = ca.Function("joint_torque", [x, w], [tau], ["x", "w"], ["tau"])
        self.deflection = ca.Function("deflection", [x], [ca.vertcat(self.J0 @ q, self.J0 @ dq)],
                                      ["x"], ["delta"])
        pose = SYMBOLIC["hand_pose"](theta, self.P)
        pose0 = np.array(SYMBOLIC["hand_pose"](self.theta0, self.P)).ravel()
        axes0 = np.array(SYMBOLIC["hand_axes"](self.theta0))
        exact = ca.vertcat(axes0 @ (pose[:2] - pose0[:2]), -(pose[2] - pose0[2]))
        self.deflection_exact = ca.Function("deflection_exact", [x], [exact], ["x"], ["delta"])
        self.hand_jacobian = ca.Function("J_H", [x], [J], ["x"], ["J_H"])
        energy = SYMBOLIC["kinetic_energy"](theta, dq, self.P) + 0.5 * ca.dot(q, self.K @ q)
        self.energy = ca.Function("energy", [x], [energy], ["x"], ["E"])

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
