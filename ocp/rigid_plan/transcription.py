"""Minimum-time direct collocation for several systems sharing one insertion z(t).

This module knows nothing of robots or chamfers. Each `CollocatedCase` brings an implicit
ODE F(x, ẋ, w) = 0, its start state, load bounds and "branches" b(x): smooth pieces whose
minimum is the allowable insertion. The transcription imposes, on a grid t_k = k T/N:

    shared insertion  z_{k+1} = z_k + h v_k + h²/2 u_k,  v_{k+1} = v_k + h u_k  (double
                      integrator, u piecewise constant), z_0 = v_0 = 0, v ≥ 0, z_N = H,
                      v ≤ v_max, |u| ≤ a_max
    every case        Radau IIA collocation of degree d on each interval (order 2d − 1 at
                      the nodes), F = 0 at the collocation points, x_0 given, w_k within
                      its bounds (piecewise constant)
    crossing rule     z_k ≤ b(x_k) at the nodes before the case's crossing node κ, and at
                      κ: h ≤ b(x_κ), z_κ ≥ h (the case is in the hole, SPEC §5); 0/1 masks
                      select the rows per node
    objective         min T

Why implicit collocation: the robot's explicit ẋ contains M(θ)⁻¹, and an explicit
integrator step composes it several times; the exact Hessian of such a step is two orders of
magnitude larger than that of F, which is linear in ẋ.

The crossing nodes enter as parameters (0/1 masks), so one build serves every solve.
Everything is scaled to order one: states by their typical size, residuals by theirs, loads
by their bound, z by H, time by a reference time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

IPOPT_OPTIONS = {
    # Start at the feasible baseline: a small barrier parameter keeps IPOPT from first
    # walking away from it into the interior. The bound push stays moderate: pushing the
    # slacks to 1e-9 (a true warm start) makes the KKT systems so ill-conditioned that
    # MUMPS's pivoting costs ten times more per iteration.
    "ipopt.mu_init": 1e-6,
    "ipopt.bound_push": 1e-5,
    # AMD ordering: on these block-banded KKT systems it beat MUMPS's automatic choice
    # (1.8 s against 2.9 s for the linearised default task, N = 100; METIS 5.1 s)
    "ipopt.mumps_pivot_order": 0,
    # MUMPS's workspace 100 % above its estimate instead of 1000 %: the same arithmetic (it
    # grows the workspace and factorises again if ever short), less memory touched per
    # factorisation (the relaxation of a sweep point 7 % faster, every number the same)
    "ipopt.mumps_mem_percent": 100,
    "ipopt.tol": 1e-8,         # on T/T_ref: far below the 1e-5 that certifies the baseline
    "ipopt.constr_viol_tol": 1e-10,
    "ipopt.max_iter": 200,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    # Not expanded to one scalar graph: forming the exact Hessian of that graph (5 M
    # instructions for the nonlinear robot, N = 50) takes longer than the whole solve in MX.
    "expand": False,
}

# FATROP (a Riccati-based interior point for stage-wise problems) with IPOPT's settings where
# they exist. It needs the stage-wise layout below: it reads the stages off the sparsity.
FATROP_OPTIONS = {
    "structure_detection": "auto",
    "expand": True,       # it evaluates the whole Jacobian and Hessian and copies the stages out
    "print_time": False,
    "fatrop": {"mu_init": 1e-6, "bound_push": 1e-5, "tol": 1e-8, "max_iter": 200,
               "print_level": 0},
}
# "ipopt-stagewise": IPOPT given the Jacobian and Hessian assembled stage by stage
# (`StageBlock`) instead of CasADi's differentiation of the whole NLP graph
SOLVERS = ("ipopt", "ipopt-stagewise", "fatrop")

# With multipliers from a neighbouring solve: IPOPT takes them, and pushes the start into
# the interior no further than a cold start does (a smaller push is the ill-conditioning
# above).
WARM_START_OPTIONS = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-5,
    "ipopt.warm_start_mult_bound_push": 1e-5,
}


@dataclass
class CollocatedCase:
    name: str
    implicit: ca.Function     # (x, ẋ, w[, r]) -> F, physical units; the ODE is F = 0
    x0: np.ndarray
    x_scale: np.ndarray
    residual_scale: np.ndarray
    w_lower: np.ndarray
    w_upper: np.ndarray
    branches: ca.Function     # x -> allowable-insertion pieces, m; (x, w) if
    depth: float              # h, m                     branches_take_load; p last if any
    branches_take_load: bool = False   # the pieces depend on the load too (gripper give)
    parameters: np.ndarray = field(default_factory=lambda: np.zeros(0))  # p of `branches`
    model_parameters: np.ndarray = field(default_factory=lambda: np.zeros(0))  # r of `implicit`

    @property
    def free_loads(self) -> np.ndarray:
        """The load components that are decision variables (the others are fixed at 0)."""
        return np.flatnonzero(self.w_upper > self.w_lower)

    @property
    def load_scale(self) -> np.ndarray:
        free = self.free_loads
        return np.maximum(np.abs(self.w_lower), np.abs(self.w_upper))[free]

    def structure(self) -> tuple:
        """What the built NLP depends on; everything else (start state, scales, loads, depth,
        p, r) is a parameter."""
        return (self.implicit.name(), self.x0.size, tuple(self.free_loads),
                self.branches.name(), self.branches_take_load, self.parameters.size,
                self.model_parameters.size)


@dataclass
class Guess:
    T: float
    z: np.ndarray             # (N+1,)
    v: np.ndarray             # (N+1,)
    u: np.ndarray             # (N,)
    x: list[np.ndarray]       # per case, states at the nodes (N+1, n_x)
    x_inner: list[np.ndarray]  # per case, at the inner collocation points (N, d−1, n_x)
    w: list[np.ndarray]       # per case (N, n_w)


@dataclass
class Solution(Guess):
    success: bool = False
    status: str = ""
    iterations: int = 0
    solve_s: float = 0.0
    multipliers: np.ndarray | None = None   # λ_g at the solution: a neighbour's warm start


def radau_points(degree: int) -> np.ndarray:
    """The collocation points τ_1..τ_d in (0, 1] (τ_d = 1)."""
    return np.array(ca.collocation_points(degree, "radau"))


def solve_opti(opti: ca.Opti) -> tuple[ca.OptiSol | ca.OptiAdvanced, bool, float, dict]:
    """Run the solver on an Opti problem: (solution, or the last iterate if it failed;
    whether it returned; wall time; its statistics). A solver that never started (refused
    the problem) raises its own error."""
    start = time.perf_counter()
    try:
        sol, success = opti.solve(), True
    except RuntimeError as exc:
        sol, success = opti.debug, False
        try:
            opti.stats()
        except RuntimeError:
            raise exc from None
    return sol, success, time.perf_counter() - start, opti.stats()


def collocation_matrix(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """τ = [0, Radau points] and D[r, j], the derivative at τ_j of the Lagrange polynomial
    that is 1 at τ_r."""
    tau = np.r_[0.0, radau_points(degree)]
    D = np.zeros((degree + 1, degree + 1))
    for r in range(degree + 1):
        basis = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        D[r] = np.polyder(basis)(tau)
    return tau, D


def collocation_residual(implicit: ca.Function, degree: int) -> ca.Function:
    """F at the d collocation points of one interval, scaled; inputs scaled too.

    (xk, inner, xnext, w, h, r, S, R) -> (n_x, d): the interval's start, its d − 1 inner
    points and its end (the last Radau point), the load, the interval length, the model's
    parameters r (if `implicit` takes any), the state scale S and the residual scale R.
    """
    n_x, n_w = implicit.size1_in(0), implicit.size1_in(2)
    n_r = implicit.size1_in(3) if implicit.n_in() > 3 else 0
    _, D = collocation_matrix(degree)
    xk = ca.SX.sym("xk", n_x)
    inner = ca.SX.sym("inner", n_x, degree - 1)
    xnext = ca.SX.sym("xnext", n_x)
    w = ca.SX.sym("w", n_w)
    h = ca.SX.sym("h")
    r = ca.SX.sym("r", n_r)
    S, R = ca.SX.sym("S", n_x), ca.SX.sym("R", n_x)
    P = ca.horzcat(xk, inner, xnext) * ca.repmat(S, 1, degree + 1)   # physical states
    res = []
    for j in range(1, degree + 1):
        xdot = P @ ca.DM(D[:, j]) / h
        F = implicit(P[:, j], xdot, w, r) if n_r else implicit(P[:, j], xdot, w)
        res.append(F / R)
    return ca.Function("collocation", [xk, inner, xnext, w, h, r, S, R], [ca.horzcat(*res)],
                       ["xk", "inner", "xnext", "w", "h", "r", "S", "R"], ["residual"])


def insertion_stage() -> tuple[ca.Function, ca.Function]:
    """The shared insertion's double integrator on one interval, in its scales (z by H, v by
    H/T_ref, u by H/T_ref², time by T_ref): (Z_k, Z_k+1, V_k, V_k+1, U_k, Hs_k, H, H/T_ref,
    H/T_ref², T_ref/N) -> the z row, and -> the v row."""
    Z0, Z1, V0, V1, U0, Hs = (ca.SX.sym(n) for n in ("Z0", "Z1", "V0", "V1", "U0", "Hs"))
    z_s, v_s, u_s, step = (ca.SX.sym(n) for n in ("z_s", "v_s", "u_s", "step"))
    h = Hs * step
    z0, z1, v0, v1, u0 = Z0 * z_s, Z1 * z_s, V0 * v_s, V1 * v_s, U0 * u_s
    ins = [Z0, Z1, V0, V1, U0, Hs, z_s, v_s, u_s, step]
    return (ca.Function("insertion_z", ins, [(z1 - z0 - h * v0 - h**2 / 2 * u0) / z_s]),
            ca.Function("insertion_v", ins, [(v1 - v0 - h * u0) / v_s]))


def crossing_rows(case: CollocatedCase) -> ca.Function:
    """The crossing rule at one node, scaled by H: (X, S, Z, before, at, h/H, H[, p][, w_left,
    w_right]) -> rows ≤ 0: before·(Z − b(x)/H) (not yet crossed: under every branch) and
    at·(h/H − b(x)/H), at·(h/H − Z) (the crossing node: in the hole). The 0/1 masks select
    the rows per node, so every row depends on one node only: a mask-weighted sum over the
    nodes would be a dense row, and the constraint Jacobian three times dearer (N = 50)."""
    n_x = case.implicit.size1_in(0)
    X, S = ca.SX.sym("X", n_x), ca.SX.sym("S", n_x)
    Z, before, at, hs, zs = (ca.SX.sym(n) for n in ("Z", "before", "at", "hs", "zs"))
    inputs = [X, S, Z, before, at, hs, zs]
    extra = []
    if case.parameters.size:
        extra.append(ca.SX.sym("p", case.parameters.size))
        inputs.append(extra[0])
    x = S * X
    if case.branches_take_load:
        n_w = case.implicit.size1_in(2)
        w_left, w_right = ca.SX.sym("w_left", n_w), ca.SX.sym("w_right", n_w)
        inputs += [w_left, w_right]
        b = ca.vertcat(case.branches(x, w_left, *extra), case.branches(x, w_right, *extra))
    else:
        b = case.branches(x, *extra)
    b = b / zs
    rows = ca.vertcat(before * (Z - b), at * (hs - b), at * (hs - Z))
    return ca.Function("crossing_rows", inputs, [rows])


@dataclass
class StageBlock:
    """Rows of the NLP that are one small function applied at every stage (interval or
    node): vec(fn.map(n)(*args)), its inputs `var` linear in the NLP's variables (selections,
    scaled by parameters), the others parameters.

    Its derivatives are taken stage by stage: the Jacobian and the Hessian of λᵀfn of one
    stage with respect to its own inputs (small scalar functions, mapped), placed on the
    block diagonal and carried to the NLP's variables by the selection D = ∂v/∂x, J = B D,
    ∇²L = Dᵀ B_λ D (the selections have no curvature). Differentiating the whole NLP
    graph instead colours all its columns at once: for the linearised robot, N = 100, the
    Jacobian took 31 ms an evaluation against 12 ms here, the Hessian 26 against 8 ms, and
    both 0.9 s to build against 0.4 s."""
    fn: ca.Function
    var: tuple[int, ...]
    args: list
    n: int

    def rows(self) -> ca.MX:
        return ca.vec(self.fn.map(self.n)(*self.args))

    def _stage(self) -> tuple[list[ca.SX], ca.SX, ca.SX]:
        ins = self.fn.sx_in()
        return ins, ca.vertcat(*[ca.vec(ins[i]) for i in self.var]), ca.vec(self.fn(*ins))

    def _selection(self, x: ca.MX) -> ca.MX | ca.DM:
        """D = ∂v/∂x, the stages' inputs stacked stage by stage."""
        selected = ca.vertcat(*[ca.reshape(self.args[i], self.fn.numel_in(i), self.n)
                                for i in self.var])
        D = ca.jacobian(ca.vec(selected), x)
        return ca.evalf(D) if not ca.symvar(D) else D   # plain selections: a 0/1 matrix

    def _block_diagonal(self, f: ca.Function, *extra: ca.MX) -> ca.MX:
        # the mapped outputs side by side hold the same nonzeros, in the same order, as the
        # block diagonal of the stages' matrices
        return ca.sparsity_cast(f.map(self.n)(*self.args, *extra),
                                ca.diagcat(*[f.sparsity_out(0)] * self.n))

    def jacobian(self, x: ca.MX) -> ca.MX:
        """∂rows/∂x."""
        ins, v, out = self._stage()
        jac = ca.Function("stage_jac", ins, [ca.jacobian(out, v)])
        return ca.mtimes(self._block_diagonal(jac), self._selection(x))

    def hessian(self, x: ca.MX, lam: ca.MX) -> ca.MX:
        """∇²_x λᵀrows for multipliers `lam` of these rows."""
        ins, v, out = self._stage()
        mu = ca.SX.sym("lam", out.numel())
        hess = ca.Function("stage_hess", [*ins, mu], [ca.hessian(ca.dot(mu, out), v)[0]])
        D = self._selection(x)
        B = self._block_diagonal(hess, ca.reshape(lam, out.numel(), self.n))
        return ca.mtimes(D.T, ca.mtimes(B, D))


class MinTimeTranscription:
    """The NLP, built once; `solve` takes a guess, crossing nodes and z-axis limits."""

    def __init__(self, cases: list[CollocatedCase], H: float, T_ref: float, N: int = 100,
                 degree: int = 2, options: dict | None = None,
                 hessian_from: MinTimeTranscription | None = None, warm_start: bool = False,
                 expand_derivatives: bool = False, solver: str = "ipopt"):
        """`hessian_from`: a transcription of the same structure (same cases, N, degree) whose
        Hessian of the Lagrangian IPOPT uses instead of this one's — e.g. that of a
        linearised model: cheap to evaluate, and the solution is still this problem's KKT
        point, since residuals and Jacobians stay exact.

        H, T_ref and each case's start state, scales, load bounds, depth, branch parameters
        and model parameters are NLP parameters: `set_problem` takes new ones for cases of
        the same `structure()` without a rebuild.
        `warm_start`: `solve` takes multipliers (a neighbour's) with the guess.
        `expand_derivatives`: IPOPT evaluates the constraint Jacobian and the Hessian as
        scalar (SX) graphs expanded from the MX ones: 2.3 s more to build (N = 100), then
        4 ms instead of 31 ms and 2 ms instead of 18 ms per evaluation — for problems
        solved many times, such as a sweep's.
        `solver`: "ipopt" (the reference), "ipopt-stagewise" (the same, with the derivatives
        assembled stage by stage: the same values to rounding, 2-3x cheaper to build and to
        evaluate; but rounding-level changes move IPOPT's path on this NLP, see MODEL.md
        §7a) or "fatrop". FATROP gets the same NLP laid out stage by stage
        (`_build_stagewise`: the variables of node k, then of interval k; the rows of
        interval k after the ones that carry its end into node k + 1); IPOPT keeps the
        layout below, whose numbers the tests and the commands were checked with."""
        if solver not in SOLVERS:
            raise ValueError(f"solver: one of {', '.join(SOLVERS)}, got {solver!r}")
        self.cases, self.H, self.N, self.T_ref, self.degree = cases, H, N, T_ref, degree
        self.stagewise = solver == "ipopt-stagewise"
        self.solver = "ipopt" if self.stagewise else solver
        self.tau = radau_points(degree)
        opti = ca.Opti()
        self.opti = opti
        if solver == "fatrop":
            if warm_start or expand_derivatives:
                raise ValueError("fatrop: no warm start and no derivative expansion (it expands "
                                 "the whole NLP itself)")
            self._build_stagewise(cases, N, degree)
            if hessian_from is not None:
                raise ValueError("fatrop: takes no Hessian from another transcription")
            solver_options = {**FATROP_OPTIONS, **(options or {})}
            self.structure = [c.structure() for c in cases]
            self.warm_start = False
            opti.solver("fatrop", solver_options)
            self.set_problem(cases, H, T_ref)
            return

        # variables of the shared insertion, scaled: z by H, time by T_ref
        # the interval length as one variable per interval, chained equal: a single T would
        # be a dense column of the constraint Jacobian and a dense row of the Hessian
        self.H_par, self.T_ref_par = opti.parameter(), opti.parameter()
        Hs = opti.variable(1, N)
        Ts = Hs[0]            # T / T_ref
        h = Hs * (self.T_ref_par / N)
        z_s, v_s = self.H_par, self.H_par / self.T_ref_par
        u_s = v_s / self.T_ref_par
        Z, V, U = opti.variable(N + 1), opti.variable(N + 1), opti.variable(N)
        z, v, u = Z * z_s, V * v_s, U * u_s

        # objective
        opti.minimize(Ts)

        # the rows of g call by call: where each ends, and the stage block it is, if any
        self.pieces: list[tuple[int, StageBlock | None]] = []

        def constrain(constraint: ca.MX | list, block: StageBlock | None = None) -> None:
            opti.subject_to(constraint)
            self.pieces.append((opti.ng, block))

        # insertion dynamics and limits
        constrain(opti.bounded(0.05, Ts, 20.0))
        constrain(Hs[1:] == Hs[:-1])
        constrain([Z[0] == 0, V[0] == 0, Z[N] == 1.0])
        if self.stagewise:    # the same rows, one interval at a time
            dynamics = [Z[:-1].T, Z[1:].T, V[:-1].T, V[1:].T, U.T, Hs, z_s, v_s, u_s,
                        self.T_ref_par / N]
            for stage in insertion_stage():
                block = StageBlock(stage, (0, 1, 2, 3, 4, 5), dynamics, N)
                constrain(block.rows() == 0, block)
        else:
            constrain((z[1:] - z[:-1] - h.T * v[:-1] - h.T**2 / 2 * u) / z_s == 0)
            constrain((v[1:] - v[:-1] - h.T * u) / v_s == 0)
        constrain(V >= 0)
        # the limits enter scaled: (limit / scale), computed in `solve`
        self.v_max, self.a_max = opti.parameter(), opti.parameter()
        constrain(V <= self.v_max)
        constrain(opti.bounded(-self.a_max, U, self.a_max))

        # every case: its dynamics, load bounds and crossing rule
        built: dict[int, ca.Function] = {}
        self.X, self.Xi, self.Xe, self.W = [], [], [], []
        self.before, self.at, self.select = [], [], []
        self.case_parameters: list[tuple[ca.MX, ...]] = []
        for c in cases:
            n_x = c.implicit.size1_in(0)
            if id(c.implicit) not in built:
                built[id(c.implicit)] = collocation_residual(c.implicit, degree)
            residual = built[id(c.implicit)]
            # decision variables only for the loads that act; the others are fixed at 0;
            # each scaled by its bound's size (a parameter), its bounds relative to that
            free = c.free_loads
            select = np.zeros((c.implicit.size1_in(2), len(free)))
            select[free, np.arange(len(free))] = 1.0
            w_scale, w_lo, w_hi = (opti.parameter(len(free)) for _ in range(3))
            depth = opti.parameter()
            p = opti.parameter(max(c.parameters.size, 1))
            r = opti.parameter(max(c.model_parameters.size, 1))
            x0, x_scale, res_scale = (opti.parameter(n_x) for _ in range(3))
            Xs = opti.variable(n_x, N + 1)
            Xi = opti.variable(n_x, (degree - 1) * N)
            Ws = opti.variable(len(free), N)
            w_phys = ca.DM(select) @ (ca.repmat(w_scale, 1, N) * Ws)     # (n_w, N)
            constrain(Xs[:, 0] == x0)
            collocation = StageBlock(residual, (0, 1, 2, 3, 4), [
                Xs[:, :-1], Xi, Xs[:, 1:], w_phys, h, r[:c.model_parameters.size], x_scale,
                res_scale], N)
            constrain(collocation.rows() == 0, collocation)
            constrain(opti.bounded(ca.repmat(w_lo, 1, N), Ws, ca.repmat(w_hi, 1, N)))

            before, at = opti.parameter(1, N + 1), opti.parameter(1, N + 1)
            args = [Xs, x_scale, Z.T, before, at, depth / z_s, z_s]
            if c.parameters.size:
                args.append(p)
            var = (0, 2)
            if c.branches_take_load:
                # at a node the load jumps: the pieces must hold under the load on either side
                args += [ca.horzcat(w_phys[:, 0], w_phys), ca.horzcat(w_phys, w_phys[:, N - 1])]
                var = (0, 2, len(args) - 2, len(args) - 1)
            rule = StageBlock(crossing_rows(c), var, args, N + 1)
            constrain(rule.rows() <= 0, rule)
            self.X.append(Xs)
            self.Xi.append(Xi)
            self.Xe.append(Xs[:, 1:])
            self.W.append(Ws)
            self.before.append(before)
            self.at.append(at)
            self.select.append(select)
            self.case_parameters.append((w_scale, w_lo, w_hi, depth, p, r, x0, x_scale,
                                         res_scale))
        self.Ts, self.Hs, self.Z, self.V, self.U = Ts, Hs, Z, V, U
        self.structure = [c.structure() for c in cases]
        self.warm_start = warm_start
        solver_options = {**IPOPT_OPTIONS, **(WARM_START_OPTIONS if warm_start else {}),
                          **(options or {})}
        if hessian_from is not None:
            solver_options["hess_lag"] = hessian_from.hessian_of_lagrangian(opti)
        if self.stagewise:
            solver_options.setdefault("hess_lag", self.hessian_of_lagrangian())
            solver_options["jac_g"] = self.derivative("nlp_jac_g")
        if expand_derivatives:
            hessian = solver_options.get("hess_lag") or self.hessian_of_lagrangian()
            solver_options["hess_lag"] = hessian.expand()
            solver_options["jac_g"] = (solver_options.get("jac_g")
                                       or self.derivative("nlp_jac_g")).expand()
        opti.solver("ipopt", solver_options)
        self.set_problem(cases, H, T_ref)

    def _case_parameters(self, c: CollocatedCase) -> tuple[ca.MX, ...]:
        """The NLP parameters of one case: load scale and bounds (scaled), depth, branch and
        model parameters, start state (scaled), state and residual scales."""
        opti, n_x, n_free = self.opti, c.implicit.size1_in(0), len(c.free_loads)
        w_scale, w_lo, w_hi = (opti.parameter(n_free) for _ in range(3))
        depth = opti.parameter()
        p = opti.parameter(max(c.parameters.size, 1))
        r = opti.parameter(max(c.model_parameters.size, 1))
        x0, x_scale, res_scale = (opti.parameter(n_x) for _ in range(3))
        return w_scale, w_lo, w_hi, depth, p, r, x0, x_scale, res_scale

    def _build_stagewise(self, cases: list[CollocatedCase], N: int, degree: int) -> None:
        """The same NLP in FATROP's layout. Node k holds the states [T/T_ref, Z, V, every
        case's x] (T/T_ref carried from node to node: its chain is the transition), interval
        k the controls [U, every case's loads, inner points and end point]; the transition
        to node k + 1 is x_{k+1} − F(x_k, u_k) = 0 with F the double integrator and the end
        points, and every other row of interval k (collocation, bounds, crossing rule at
        node k) follows it. A compliant gripper's crossing rows need the load of the
        interval before a node, which no stage holds: not offered."""
        if any(c.branches_take_load for c in cases):
            raise ValueError("fatrop: a compliant gripper's crossing rule couples two intervals")
        opti, d = self.opti, degree
        self.H_par, self.T_ref_par = opti.parameter(), opti.parameter()
        self.v_max, self.a_max = opti.parameter(), opti.parameter()
        n_x = [c.implicit.size1_in(0) for c in cases]
        n_free = [len(c.free_loads) for c in cases]
        states, controls = [], []   # declared in the order x_0, u_0, x_1, u_1, ..., x_N
        for k in range(N + 1):
            states.append(opti.variable(3 + sum(n_x)))
            if k < N:
                controls.append(opti.variable(1 + sum(f + d * n for f, n in zip(n_free, n_x))))
        # named views of the stage vectors, the same as the other layout's variables
        Hs_all = ca.horzcat(*[s[0] for s in states])
        self.Hs, self.Ts = Hs_all, states[0][0]
        self.Z = ca.vertcat(*[s[1] for s in states])
        self.V = ca.vertcat(*[s[2] for s in states])
        self.U = ca.vertcat(*[u[0] for u in controls])
        self.X, self.Xi, self.Xe, self.W = [], [], [], []
        self.before, self.at, self.select = [], [], []
        self.case_parameters = []
        offset_x, offset_u = 3, 1
        for c, nx, nf in zip(cases, n_x, n_free):
            self.X.append(ca.horzcat(*[s[offset_x:offset_x + nx] for s in states]))
            offset_x += nx
            self.W.append(ca.horzcat(*[u[offset_u:offset_u + nf] for u in controls]))
            offset_u += nf
            self.Xi.append(ca.horzcat(*[ca.reshape(u[offset_u:offset_u + (d - 1) * nx],
                                                   nx, d - 1) for u in controls]))
            offset_u += (d - 1) * nx
            self.Xe.append(ca.horzcat(*[u[offset_u:offset_u + nx] for u in controls]))
            offset_u += nx
            select = np.zeros((c.implicit.size1_in(2), nf))
            select[c.free_loads, np.arange(nf)] = 1.0
            self.select.append(select)
            self.case_parameters.append(self._case_parameters(c))
            self.before.append(opti.parameter(1, N + 1))
            self.at.append(opti.parameter(1, N + 1))
        opti.minimize(self.Ts)

        # each case's collocation residuals and crossing rows, one mapped call each, cut into
        # the stages' columns
        h = Hs_all[:N] * (self.T_ref_par / N)
        z_s = self.H_par
        residuals, crossing = [], []
        built: dict[int, ca.Function] = {}
        for i, c in enumerate(cases):
            w_scale, w_lo, w_hi, depth, p, r, x0, x_scale, res_scale = self.case_parameters[i]
            if id(c.implicit) not in built:
                built[id(c.implicit)] = collocation_residual(c.implicit, degree).map(N)
            w_phys = ca.DM(self.select[i]) @ (ca.repmat(w_scale, 1, N) * self.W[i])
            R = built[id(c.implicit)](self.X[i][:, :N], self.Xi[i], self.Xe[i], w_phys, h,
                                      r[:c.model_parameters.size], x_scale, res_scale)
            residuals.append([ca.vec(R[:, k * d:(k + 1) * d]) for k in range(N)])
            args = [self.X[i], x_scale, self.Z.T, self.before[i], self.at[i], depth / z_s, z_s]
            if c.parameters.size:
                args.append(p)
            rows = crossing_rows(c).map(N + 1)(*args)
            crossing.append([rows[:, k] for k in range(N + 1)])

        for k in range(N):
            s, u = states[k], controls[k]
            hs = s[0] / N     # h / T_ref
            # z and v in their scales: (z_{k+1} − z_k − h v_k − h²/2 u_k)/H, (v_{k+1} − v_k − h u_k)/(H/T_ref)
            carried = [s[0], s[1] + hs * (s[2] + hs / 2 * u[0]), s[2] + hs * u[0]]
            carried += [self.Xe[i][:, k] for i in range(len(cases))]
            opti.subject_to(states[k + 1] - ca.vertcat(*carried) == 0)
            if k == 0:
                opti.subject_to(opti.bounded(0.05, s[0], 20.0))
                opti.subject_to([s[1] == 0, s[2] == 0])
                for i in range(len(cases)):
                    opti.subject_to(self.X[i][:, 0] == self.case_parameters[i][6])
            opti.subject_to(opti.bounded(0.0, s[2], self.v_max))
            opti.subject_to(opti.bounded(-self.a_max, u[0], self.a_max))
            for i in range(len(cases)):
                w_lo, w_hi = self.case_parameters[i][1:3]
                opti.subject_to(residuals[i][k] == 0)
                opti.subject_to(opti.bounded(w_lo, self.W[i][:, k], w_hi))
                opti.subject_to(crossing[i][k] <= 0)
        opti.subject_to(opti.bounded(0.0, states[N][2], self.v_max))
        opti.subject_to(states[N][1] == 1.0)
        for i in range(len(cases)):
            opti.subject_to(crossing[i][N] <= 0)

    def hessian_of_lagrangian(self, other: ca.Opti | None = None) -> ca.Function:
        """IPOPT's (x, p, λ_f, λ_g) -> triu(∇²L) of this NLP; checked against `other`'s sizes."""
        o = self.opti
        if other is not None and (other.x.shape != o.x.shape or other.g.shape != o.g.shape
                                  or other.p.shape != o.p.shape):
            raise ValueError("hessian_from: the two transcriptions differ in structure")
        return self.derivative("nlp_hess_l")

    def derivative(self, name: str) -> ca.Function:
        """One of the derivative Functions this NLP's solver would build (`nlp_jac_g`,
        `nlp_hess_l`), in MX, with its signature (IPOPT's Hessian is the upper triangle,
        FATROP's the gradient and the whole Hessian), made by the same factory the solver
        uses, without building a solver and all its other derivatives."""
        if self.stagewise:
            return self._stagewise_derivative(name)
        o = self.opti
        nlp = ca.Function("nlp", [o.x, o.p], [o.f, o.g], ["x", "p"], ["f", "g"])
        outputs = {("ipopt", "nlp_hess_l"): ["triu:hess:gamma:x:x"],
                   ("fatrop", "nlp_hess_l"): ["grad:gamma:x", "hess:gamma:x:x"]}
        if name == "nlp_jac_g":
            return nlp.factory(name, ["x", "p"], ["g", "jac:g:x"])
        return nlp.factory(name, ["x", "p", "lam:f", "lam:g"], outputs[(self.solver, name)],
                           {"gamma": ["f", "g"]})

    def _stagewise_derivative(self, name: str) -> ca.Function:
        """IPOPT's `nlp_jac_g` or `nlp_hess_l`, assembled: the stage blocks (collocation,
        crossing rule, the insertion's double integrator) by `StageBlock`, the other rows
        (bounds, fixed values, the chain of interval lengths: linear) by CasADi's AD of those
        rows alone."""
        o = self.opti
        x, p = o.x, o.p
        ends = [0] + [end for end, _ in self.pieces]
        g_pieces = ca.vertsplit(o.g, ends)     # the rows as they were given, call by call
        plain = [i for i, (_, block) in enumerate(self.pieces) if block is None]
        g_plain = ca.vertcat(*[g_pieces[i] for i in plain])
        if name == "nlp_jac_g":
            J_plain = ca.jacobian(g_plain, x)
            J_plain = ca.evalf(J_plain) if not ca.symvar(J_plain) else J_plain
            rows, at = [], 0
            for i, (end, block) in enumerate(self.pieces):
                if block is None:
                    rows.append(J_plain[at:at + end - ends[i], :])
                    at += end - ends[i]
                else:
                    rows.append(block.jacobian(x))
            return ca.Function(name, [x, p], [o.g, ca.vertcat(*rows)], ["x", "p"],
                               ["g", "jac_g_x"])
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", o.ng)
        lam_plain = ca.vertcat(*[lam_g[ends[i]:ends[i + 1]] for i in plain])
        H = ca.hessian(ca.dot(lam_plain, g_plain), x)[0]    # zero for linear rows
        for i, (end, block) in enumerate(self.pieces):
            if block is not None:
                H = H + block.hessian(x, lam_g[ends[i]:end])
        return ca.Function(name, [x, p, lam_f, lam_g], [ca.triu(H)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def collocation_times(self, T: float) -> np.ndarray:
        """The inner collocation times, (N, d − 1)."""
        h = T / self.N
        return (np.arange(self.N)[:, None] + self.tau[None, :-1]) * h

    def crossing_masks(self, nodes: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        masks = []
        for k in nodes:
            before = np.zeros(self.N + 1)
            before[:k] = 1.0
            at = np.zeros(self.N + 1)
            at[k] = 1.0
            masks.append((before, at))
        return masks

    def set_problem(self, cases: list[CollocatedCase], H: float, T_ref: float) -> None:
        """New values for the NLP's parameters: cases of the built structure (ValueError
        otherwise), their start states, scales, load bounds, depths, branch and model
        parameters, H and T_ref."""
        if [c.structure() for c in cases] != self.structure:
            raise ValueError("these cases differ in structure from the built NLP's")
        opti = self.opti
        self.cases, self.H, self.T_ref = cases, H, T_ref
        opti.set_value(self.H_par, H)
        opti.set_value(self.T_ref_par, T_ref)
        for c, (w_scale, w_lo, w_hi, depth, p, r, x0, x_scale, res_scale) in zip(
                cases, self.case_parameters):
            opti.set_value(r, c.model_parameters if c.model_parameters.size else 0.0)
            opti.set_value(x0, c.x0 / c.x_scale)
            opti.set_value(x_scale, c.x_scale)
            opti.set_value(res_scale, c.residual_scale)
            scale = c.load_scale
            opti.set_value(w_scale, scale)
            opti.set_value(w_lo, c.w_lower[c.free_loads] / scale)
            opti.set_value(w_hi, c.w_upper[c.free_loads] / scale)
            opti.set_value(depth, c.depth)
            opti.set_value(p, c.parameters if c.parameters.size else 0.0)

    @property
    def scales(self) -> tuple[float, float, float]:
        """z, ż, z̈ scales: H, H/T_ref, H/T_ref²."""
        return self.H, self.H / self.T_ref, self.H / self.T_ref**2

    def solve(self, guess: Guess, crossing_nodes: list[int],
              v_max: float = np.inf, a_max: float = np.inf,
              multipliers: np.ndarray | None = None) -> Solution:
        """Solve from `guess` for the problem last set (by the constructor or `set_problem`);
        with `warm_start`, from `multipliers` too (zero if none are given)."""
        opti, N, d = self.opti, self.N, self.degree
        z_s, v_s, u_s = self.scales
        big = 1e6  # "no limit", in scaled units
        opti.set_value(self.v_max, min(v_max / v_s, big))
        opti.set_value(self.a_max, min(a_max / u_s, big))
        for (before, at), pb, pa in zip(self.crossing_masks(crossing_nodes), self.before, self.at):
            opti.set_value(pb, before[None, :])
            opti.set_value(pa, at[None, :])
        opti.set_initial(self.Hs, np.full(self.Hs.shape, guess.T / self.T_ref))
        opti.set_initial(self.Z, guess.z / z_s)
        opti.set_initial(self.V, guess.v / v_s)
        opti.set_initial(self.U, guess.u / u_s)
        for c, Xs, Xi, Xe, Ws, sel, x, xi, w in zip(self.cases, self.X, self.Xi, self.Xe, self.W,
                                                     self.select, guess.x, guess.x_inner, guess.w):
            opti.set_initial(Xs, (x / c.x_scale).T)
            opti.set_initial(Xi, (xi / c.x_scale).reshape(N * (d - 1), -1).T)
            opti.set_initial(Xe, (x[1:] / c.x_scale).T)   # the same variables in IPOPT's layout
            opti.set_initial(Ws, sel.T @ w.T / c.load_scale[:, None])
        if self.warm_start:
            opti.set_initial(opti.lam_g, 0.0 if multipliers is None else multipliers)
        sol, success, elapsed, stats = solve_opti(opti)
        value = sol.value

        def states(c: CollocatedCase, Xs: ca.MX, Xi: ca.MX) -> tuple[np.ndarray, np.ndarray]:
            nodes = np.array(value(Xs)).T * c.x_scale
            inner = np.array(value(Xi)).T.reshape(N, d - 1, -1) * c.x_scale
            return nodes, inner

        x, x_inner = zip(*(states(c, Xs, Xi) for c, Xs, Xi in zip(self.cases, self.X, self.Xi)))
        return Solution(
            T=float(value(self.Ts)) * self.T_ref,
            z=np.array(value(self.Z)).ravel() * z_s,
            v=np.array(value(self.V)).ravel() * v_s,
            u=np.array(value(self.U)).ravel() * u_s,
            x=list(x),
            x_inner=list(x_inner),
            w=[(sel @ (c.load_scale[:, None] * np.array(value(Ws)).reshape(sel.shape[1], N))).T
               for c, sel, Ws in zip(self.cases, self.select, self.W)],
            success=success and stats.get("success", False),
            status=(str(stats.get("return_status", "unknown")) if self.solver == "ipopt" else
                    f"FATROP return flag {stats.get('fatrop', {}).get('return_flag', '?')}"
                    + (" (success)" if stats.get("success") else "")),
            iterations=int(stats.get("iter_count", 0)),
            solve_s=elapsed,
            multipliers=np.array(value(opti.lam_g)).ravel(),
        )
