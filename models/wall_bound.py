"""A bound on every load the walls can put on the parts later, from the energy left in the arm.

Once the peg is below the chamfer on every side and z is held, nothing adds energy to the
contacted arm: its kinetic and spring energy plus the walls' potential,

    E = T(θ, θ̇) + ½ qᵀ K q + U_w(Δ),   Δ = J_H(θ0) q,

can only fall (joint damping, the walls' Hunt–Crossley damping). Since T ≥ 0 and
½ qᵀ K q = ½ Δᵀ C⁻¹ Δ with the hand's compliance C = J0 K⁻¹ J0ᵀ, every later configuration
lies in the set U(Δ) = ½ Δᵀ C⁻¹ Δ + U_w(Δ) ≤ E, and every later load is at most its maximum
over that set.

Every load is a combination of the corners' overhangs o_c(Δ) (affine in Δ but for the
corner's O(ψ²) curvature, relative 1e-3): a side's normal force is K Σ_c (o_c)₊ over its two
corners, the moment and the lateral loads are signed sums Σ_c β_c (o_c)₊ with |β_c| bounded
(the moment's lever u'(ψ) ≤ b/2). Dropping the negative terms and writing (x)₊ = max(x, 0)
turns each bound into the largest, over subsets S of corners, of max Σ_{c∈S} β_c o_c(Δ) on the
set: a linear form over a convex set, whose maximum IPOPT finds (the KKT point of a convex
problem is its global maximum). So the bound holds however long one looks.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import os
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.compiled import Columns, cache_dir, compiled
from models.contact import _SIDE_AXES, LAW, PARAMETERS, ContactLaw, LoadLimits, law_parameters
from models.peg_hole import MisalignedPeg, corner_excursion

BOUND_VERSION = 2.0   # raise when the bound's computation changes (invalidates the disk cache)
SUBPROBLEM_COLUMNS = 3 + 1 + 8 + len(PARAMETERS) + 9   # Δ, t, w, the law's p, C⁻¹
LARGEST_BATCH = 4096   # rows a call of the mapped bound functions (more: several calls)


@functools.cache
def bound_sources() -> tuple[ca.Function, ca.Function, ca.Function]:
    """newton([Δ, t, w, p, C⁻¹]) -> [φ, ∇φ, vec ∇²φ, U, wᵀo] of φ = U(Δ) − t wᵀo(Δ), the
    same without the derivatives (value: [φ, U, wᵀo], for line searches and brackets), and
    overhang(Δ, p, C⁻¹) -> [o, vec ∂o/∂Δ], for any case (the law's parameter vector p,
    `models.contact.PARAMETERS`) and any hand compliance C: built once, symbolic
    (`bound_functions` compiles them, `mapped` their maps)."""
    delta, t, w = ca.SX.sym("delta", 3), ca.SX.sym("t"), ca.SX.sym("w", 8)
    p, c9 = ca.SX.sym("p", len(PARAMETERS)), ca.SX.sym("cinv", 9)
    cinv = ca.reshape(c9, 3, 3)      # column-major, as numpy's order="F"
    d, s = p[0:3], p[3:6]
    tan_a, width, clearance = (p[PARAMETERS.index(n)] for n in ("tan_alpha", "peg_width",
                                                                "clearance"))
    U = 0.5 * ca.dot(delta, cinv @ delta) + LAW["wall_energy"](delta, p)
    excursion = corner_excursion(d[2] - s[2] * delta[2], width, tan_a)
    overhang = ca.vertcat(*[sigma * (d[j] - s[j] * delta[j]) - clearance + corner * excursion
                            for j, sigma in _SIDE_AXES for corner in (1.0, -1.0)])
    phi = U - t * ca.dot(w, overhang)
    hess, grad = ca.hessian(phi, delta)
    # one input row and one output row per subproblem, so that a batch passes to and from
    # numpy in one piece
    row = ca.vertcat(delta, t, w, p, c9)
    newton = ca.Function("wall_bound_newton", [row],
                         [ca.vertcat(phi, grad, ca.vec(hess), U, ca.dot(w, overhang))])
    value = ca.Function("wall_bound_value", [row], [ca.vertcat(phi, U, ca.dot(w, overhang))])
    geometry = ca.Function("wall_bound_overhang", [delta, p, c9],
                           [ca.vertcat(overhang, ca.vec(ca.jacobian(overhang, delta)))])
    return newton, value, geometry


@functools.cache
def bound_functions() -> tuple[ca.Function, ca.Function, ca.Function]:
    """`bound_sources` compiled (`models.compiled`), and their maps at every batch size
    loaded: called before forking, so that worker processes inherit them instead of each
    loading them again (8–12 ms a size)."""
    loaded = tuple(compiled(list(bound_sources()), "wall_bound"))
    size = 8
    while size <= LARGEST_BATCH:
        mapped(0, size), mapped(1, size)
        size *= 2
    return loaded


@functools.cache
def mapped(which: int, n: int) -> Columns:
    """`bound_sources()[which]` over n rows at once, the map compiled (one library per size,
    compiled once per machine)."""
    f = bound_sources()[which]
    return Columns(f, shared=[], batch=n, compile_as=f.name())


def _batch(n: int) -> int:
    """Batches are evaluated at the powers of two from 8 to LARGEST_BATCH (more rows: in
    several batches); a padded row costs a third of what a row of the map of the compiled
    Function did, so doubling at most still pays."""
    return min(max(8, 1 << (n - 1).bit_length()), LARGEST_BATCH)


def _rows(which: int, delta: np.ndarray, t: np.ndarray, w: np.ndarray, q: np.ndarray
          ) -> np.ndarray:
    """The family's Function `which` of every row (q: the row's p and C⁻¹, flattened),
    one output column per row."""
    n = len(t)
    rows = np.empty((n, SUBPROBLEM_COLUMNS))
    rows[:, :3], rows[:, 3], rows[:, 4:12], rows[:, 12:] = delta, t, w, q
    return mapped(which, _batch(n))(rows)[0].T


def _newton(delta: np.ndarray, t: np.ndarray, w: np.ndarray, q: np.ndarray
            ) -> list[np.ndarray]:
    """φ, ∇φ, ∇²φ, U and wᵀo of every row."""
    out = _rows(0, delta, t, w, q)
    n = len(t)
    return [out[0], out[1:4].T, out[4:13].T.reshape(n, 3, 3), out[13], out[14]]


def _value(delta: np.ndarray, t: np.ndarray, w: np.ndarray, q: np.ndarray) -> np.ndarray:
    """φ, U and wᵀo of every row (3, n)."""
    return _rows(1, delta, t, w, q)


HALVINGS = 0.5 ** np.arange(8)   # Newton's step lengths tried, longest first


def _minimise(delta: np.ndarray, t: np.ndarray, w: np.ndarray, q: np.ndarray,
              iterations: int = 25) -> np.ndarray:
    """argmin U(Δ) − t wᵀo(Δ) for every row, by Newton's method with step halving; a row
    stops when its Newton decrement is below 1e-14 of its U, or when eight halvings find no
    decrease (both: round-off level). Every row's result is its own: the rows only share
    the calls."""
    delta = delta.copy()
    live = np.arange(len(t))
    for _ in range(iterations):
        phi, grad, H, U, _ = _newton(delta[live], t[live], w[live], q[live])
        step = -np.linalg.solve(H, grad[..., None])[..., 0]
        decrement = -np.einsum("ki,ki->k", grad, step)
        active = decrement > 1e-14 * np.maximum(np.abs(U), 1e-12)
        live, phi, step, decrement = live[active], phi[active], step[active], decrement[active]
        if not len(live):
            break
        # the full step first; where it does not decrease φ, the seven halvings at once
        # (the first that decreases is taken: what halving one at a time would take)
        pending = np.ones(len(live), bool)     # no decrease found yet
        for sizes in (HALVINGS[:1], HALVINGS[1:]):
            rows = np.flatnonzero(pending)
            if not len(rows):
                break
            m = len(sizes)
            at = np.repeat(rows, m)
            size = np.tile(sizes, len(rows))
            trial = delta[live[at]] + size[:, None] * step[at]
            worse = (_value(trial, t[live[at]], w[live[at]], q[live[at]])[0] > (
                phi[at] - 0.25 * size * decrement[at] + 1e-15 * np.abs(phi[at]))).reshape(-1, m)
            found = ~worse.all(axis=1)
            first = np.argmin(worse, axis=1)[found]
            taken = rows[found]
            delta[live[taken]] = trial.reshape(len(rows), m, -1)[found, first]
            pending[taken] = False
        live = live[~pending]
        if not len(live):
            break
    return delta


def _minimise_both(d_a: np.ndarray, t_a: np.ndarray, d_b: np.ndarray, t_b: np.ndarray,
                   w: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`_minimise` of the same rows from two starts at two multipliers, in one set of calls
    (every row's result is its own, so each half is what it would be alone)."""
    n = len(t_a)
    both = _minimise(np.vstack([d_a, d_b]), np.r_[t_a, t_b], np.vstack([w, w]),
                     np.vstack([q, q]))
    return both[:n], both[n:]


@dataclass
class WallBound:
    """The largest later loads at energy E: per side normal force (N), |Fx|, |Fy| (N), |τz|
    (N m); and their largest ratio to the limits."""

    energy: float
    normal: np.ndarray       # per side (SIDES)
    load: np.ndarray         # |Fx|, |Fy|, |τz|
    ratio: float


class WallBoundProblem:
    """One case in the hole: the arm's potential U(Δ) with the walls, its rest, and the
    largest loads over U(Δ) ≤ E.

    Each subproblem max_Δ wᵀo(Δ) s.t. U(Δ) ≤ E is solved through its dual: for t > 0,
    Δ(t) = argmin U(Δ) − t wᵀo(Δ) (a strongly convex minimisation, by Newton's method), with
    U(Δ(t)) and wᵀo(Δ(t)) both increasing in t; t is bracketed around U(Δ(t)) = E (`bounds`:
    secant estimates probed at ± precision/2), and the value at the bracket's upper end
    bounds the maximum from above. All subproblems of a
    bound, and of every problem given to `bounds` at once, share the mapped calls of one
    compiled Function; each problem's numbers are those it has alone."""

    def __init__(self, peg: MisalignedPeg, law: ContactLaw, compliance: np.ndarray,
                 limits: LoadLimits, gripper: float = 0.0):
        self.limits = limits
        tan_a = peg.tan_alpha
        p = law_parameters(peg, law, gripper)
        # everything the results depend on, for the disk cache (and the code's version)
        self.numbers = np.r_[p, np.ravel(compliance), limits.mode == "contact", limits.Fx,
                             limits.Fy, limits.tau_z, limits.normal_max, BOUND_VERSION]
        self.q = np.r_[p, np.ravel(np.linalg.inv(compliance), order="F")]
        s = peg.signs
        # a corner's wall force per metre of overhang: its half of the side's stiffness,
        # times tan² α (the wall's lateral stiffness)
        K = p[PARAMETERS.index("corner_stiffness")] * tan_a**2
        lever = peg.peg_width / 2.0
        # β of each corner (rows) in each load (columns: normal per side, Fx, Fy, τz)
        beta = np.zeros((8, 7))
        for c, ((j, sigma), corner) in enumerate(itertools.product(_SIDE_AXES, (1.0, -1.0))):
            beta[c, c // 2] = K
            beta[c, 4 + j] = K * sigma * s[j]
            beta[c, 6] = K * lever * corner * s[2]
        self.beta = beta
        self.rest = _minimise(np.zeros((1, 3)), np.zeros(1), np.zeros((1, 8)), self.q[None])[0]
        self.rest_energy = float(self._evaluate(self.rest[None], np.zeros(1),
                                                np.zeros((1, 8)))[3][0])
        self.subproblems = self._subproblems()

    def _subproblems(self) -> list[tuple[int, float, np.ndarray]]:
        """(load, sign, weights) of every subproblem the task's load mode judges."""
        judged = (0, 1, 2, 3, 6) if self.limits.mode == "contact" else (4, 5, 6)
        out = []
        for k in judged:
            for sign in ((1.0,) if k < 4 else (1.0, -1.0)):
                pushing = np.flatnonzero(sign * self.beta[:, k] > 0.0)
                for size in range(1, len(pushing) + 1):
                    for subset in itertools.combinations(pushing, size):
                        w = np.zeros(8)
                        w[list(subset)] = sign * self.beta[list(subset), k]
                        out.append((k, sign, w))
        return out

    def _evaluate(self, delta: np.ndarray, t: np.ndarray, w: np.ndarray) -> list[np.ndarray]:
        return _newton(delta, t, w, np.repeat(self.q[None], len(t), axis=0))

    def potential(self, delta: np.ndarray) -> float:
        """U(Δ): the arm's spring energy and the walls' potential, J."""
        return float(self._evaluate(np.atleast_2d(delta), np.zeros(1), np.zeros((1, 8)))[3][0])

    def _geometry(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = len(PARAMETERS)
        out = np.array(bound_functions()[2](delta, self.q[:k], self.q[k:])).ravel()
        return out[:8], out[8:].reshape(3, 8).T

    def overhang(self, delta: np.ndarray) -> np.ndarray:
        return self._geometry(np.asarray(delta, float))[0]

    def loads_at(self, delta: np.ndarray) -> np.ndarray:
        """[normal per side (4), Fx, Fy, τz] at Δ, with the moment's lever at its bound b/2
        (what the bound uses)."""
        return np.maximum(self.overhang(delta), 0.0) @ self.beta

    def rest_ratio(self) -> float:
        """The largest load / allowable with the arm at rest in the hole: above 1, the parts
        at rest already press a wall with more than the allowable, at any speed."""
        return self._finish(self.rest_energy, self.loads_at(self.rest)).ratio

    def bound(self, energy: float, rounds: int = 40, precision: float = 1e-7) -> WallBound:
        """The largest of every judged load over U(Δ) ≤ energy (see the module docstring);
        the dual's bracket on log t narrowed to `precision`."""
        return bounds([self], [energy], rounds, precision)[0]

    def _finish(self, energy: float, values: np.ndarray) -> WallBound:
        normal, load = values[:4], values[4:]
        lim = self.limits
        if lim.mode == "contact":
            ratio = max(normal.max() / lim.normal_max, load[2] / lim.tau_z)
        else:
            ratio = max(load[0] / lim.Fx, load[1] / lim.Fy, load[2] / lim.tau_z)
        return WallBound(energy=float(energy), normal=normal, load=load, ratio=float(ratio))

    def allowed_energy(self, ratio: float = 1.0, rtol: float = 1e-3) -> float:
        """The largest energy whose bound stays within `ratio` of the limits, or the rest
        energy if even that is not. The bound grows about like the square root of the energy
        above rest, so the search runs on that root: secant steps kept in a bracket. Kept on
        disk (`models.compiled.cache_dir`) by the hash of everything it depends on."""
        key = hashlib.sha256(np.r_[self.numbers, ratio, rtol].tobytes()).hexdigest()[:24]
        kept = cache_dir() / "allowed_energy" / f"{key}.txt"
        if kept.exists():
            return float(kept.read_text())
        value = self._allowed_energy(ratio, rtol)
        kept.parent.mkdir(parents=True, exist_ok=True)
        partial = kept.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(repr(value))
        partial.replace(kept)
        return value

    def _allowed_energy(self, ratio: float, rtol: float) -> float:
        def excess(r: float) -> float:
            return self.bound(self.rest_energy + r * r, precision=1e-5).ratio - ratio

        lo, f_lo = 0.0, excess(0.0)
        if f_lo > 0.0:
            return self.rest_energy
        hi = 1e-3
        f_hi = excess(hi)
        while f_hi <= 0.0:
            lo, f_lo, hi = hi, f_hi, 4.0 * hi
            f_hi = excess(hi)
        while hi - lo > rtol * hi:
            r = hi - f_hi * (hi - lo) / (f_hi - f_lo)
            r = min(max(r, lo + 0.1 * (hi - lo)), hi - 0.1 * (hi - lo))
            f = excess(r)
            lo, f_lo, hi, f_hi = (r, f, hi, f_hi) if f <= 0.0 else (lo, f_lo, r, f)
        return self.rest_energy + lo * lo


WARM_WIDTH = 0.03   # a warm start's bracket: the last one's ends moved this far apart (log t)


def bounds(problems: list[WallBoundProblem], energies, rounds: int = 40,
           precision: float = 1e-7, warm: dict | list[dict | None] | None = None
           ) -> list[WallBound]:
    """`WallBoundProblem.bound` of each problem at its energy, all subproblems of all
    problems in the same mapped calls. A problem's bracket is widened and narrowed until
    every one of its own subproblems is within `precision` (and no longer), so each answer
    is the one its problem gives alone, whatever it is batched with.

    `warm`: one dict per problem (or one dict for a single problem) that keeps the brackets
    and minimisers of that problem's last call; a next call whose problem has the same
    subproblems starts from them, widened by WARM_WIDTH, instead of from the rest (for a
    sequence of nearby points, such as a local search's: still an upper bound to
    `precision`, but one that depends on the sequence). A problem's rows start and end as
    they would alone, so several searches can share the calls."""
    energies = np.asarray(energies, float)
    values = np.array([np.abs(p.loads_at(p.rest)) for p in problems]).reshape(len(problems), 7)
    above = [i for i, p in enumerate(problems) if energies[i] > p.rest_energy]
    if above:
        owner = np.concatenate([np.full(len(problems[i].subproblems), i) for i in above])
        load = np.concatenate([[k for k, _, _ in problems[i].subproblems] for i in above])
        w = np.vstack([[sub[2] for sub in problems[i].subproblems] for i in above])
        q = np.vstack([problems[i].q for i in owner])
        rest = np.vstack([problems[i].rest for i in owner])
        E = energies[owner]
        n = len(owner)
        rest_energy = np.array([problems[i].rest_energy for i in owner])
        if isinstance(warm, dict):       # one problem's; ignored for several
            warms = [warm] if len(problems) == 1 else [None] * len(problems)
        else:
            warms = [None] * len(problems) if warm is None else list(warm)
        signatures = {i: (w[owner == i] != 0.0).tobytes() + load[owner == i].tobytes()
                      for i in above}
        hot = np.array([warms[i] is not None and warms[i].get("signature") == signatures[i]
                        for i in owner], bool)
        lo, hi = np.empty(n), np.empty(n)
        d_lo, d_hi = np.empty((n, 3)), np.empty((n, 3))
        if hot.any():     # from the last call's brackets and minimisers
            rows = np.flatnonzero(hot)
            kept = {i: warms[i] for i in np.unique(owner[rows])}
            lo[rows] = np.concatenate([kept[i]["lo"] for i in kept]) * np.exp(-WARM_WIDTH)
            hi[rows] = np.concatenate([kept[i]["hi"] for i in kept]) * np.exp(WARM_WIDTH)
            d_lo[rows], d_hi[rows] = _minimise_both(
                np.vstack([kept[i]["d_lo"] for i in kept]), lo[rows],
                np.vstack([kept[i]["d_hi"] for i in kept]), hi[rows], w[rows], q[rows])
        if not hot.all():  # from the rest: t where the quadratic model of U reaches E, ×4
            rows = np.flatnonzero(~hot)
            cold = [i for i in above if not hot[owner == i].any()]
            H = _newton(rest[rows], np.zeros(len(rows)), np.zeros((len(rows), 8)), q[rows])[2]
            J = np.array([problems[i]._geometry(problems[i].rest)[1] for i in cold])
            J = J[np.searchsorted(cold, owner[rows])]
            slope = np.einsum("ki,kij->kj", w[rows], J)        # ∇(wᵀo) at the rest
            curvature = np.einsum("ki,kij,kj->k", slope, np.linalg.inv(H), slope)
            t_mid = np.sqrt(2.0 * (E[rows] - rest_energy[rows]) / np.maximum(curvature, 1e-300))
            lo[rows], hi[rows] = t_mid / 2.0, t_mid * 2.0
            d_lo[rows] = _minimise(rest[rows], lo[rows], w[rows], q[rows])
            d_hi[rows] = _minimise(d_lo[rows], hi[rows], w[rows], q[rows])

        def per_problem(flags: np.ndarray) -> np.ndarray:
            """Rows whose problem has any flagged row."""
            hit = np.zeros(len(problems), bool)
            hit[owner[flags]] = True
            return hit[owner]

        open_ = np.ones(n, bool)
        for _ in range(20):    # widen until U(Δ(lo)) ≤ E ≤ U(Δ(hi))
            rows = np.flatnonzero(open_)
            m = len(rows)
            U = _value(np.vstack([d_lo[rows], d_hi[rows]]), np.r_[lo[rows], hi[rows]],
                       np.vstack([w[rows], w[rows]]), np.vstack([q[rows], q[rows]]))[1]
            U_lo, U_hi = U[:m], U[m:]
            low, high = np.zeros(n, bool), np.zeros(n, bool)
            low[rows], high[rows] = U_lo > E[rows], U_hi < E[rows]
            open_ &= per_problem(low | high)
            if not open_.any():
                break
            lo = np.where(low, lo / 4.0, lo)
            hi = np.where(high, hi * 4.0, hi)
            rows = np.flatnonzero(open_)
            d_lo[rows], d_hi[rows] = _minimise_both(d_lo[rows], lo[rows], d_hi[rows], hi[rows],
                                                    w[rows], q[rows])
        # the root of g(x) = log(U(Δ(eˣ)) − U_rest) − log(E − U_rest), nearly linear in
        # x = log t (slope ≈ 2): a secant estimate, probed at ± precision/2, brackets the
        # root to `precision` in a round or two; a round that does not halve the bracket
        # is followed by a bisection
        def g(d: np.ndarray, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
            U = _value(d, np.exp(x), w[rows], q[rows])[1]
            return np.log(np.maximum(U - rest_energy[rows], 1e-300)) - np.log(
                E[rows] - rest_energy[rows])

        x_lo, x_hi = np.log(lo), np.log(hi)
        every = np.arange(n)
        g_both = g(np.vstack([d_lo, d_hi]), np.r_[x_lo, x_hi], np.r_[every, every])
        g_lo, g_hi = g_both[:n], g_both[n:]
        bisect = np.zeros(n, bool)
        open_ = np.ones(n, bool)
        for _ in range(rounds):
            open_ &= per_problem(x_hi - x_lo > precision)
            rows = np.flatnonzero(open_)
            if not len(rows):
                break
            a, b, glo, ghi = x_lo[rows], x_hi[rows], g_lo[rows], g_hi[rows]
            width = b - a
            secant = a - glo * width / np.where(ghi > glo, ghi - glo, 1.0)
            guess = np.where(bisect[rows] | ~(ghi > glo), 0.5 * (a + b), secant)
            probes = [np.clip(guess - 0.5 * precision, a, b), np.clip(guess + 0.5 * precision, a, b)]
            for x in probes:
                d = _minimise(np.where((x - a < b - x)[:, None], d_lo[rows], d_hi[rows]),
                              np.exp(x), w[rows], q[rows])
                value = g(d, x, rows)
                below = value <= 0.0
                inside = (x > x_lo[rows]) & (x < x_hi[rows])
                up, down = rows[below & inside], rows[~below & inside]
                x_lo[up], g_lo[up], d_lo[up] = x[below & inside], value[below & inside], \
                    d[below & inside]
                x_hi[down], g_hi[down], d_hi[down] = x[~below & inside], \
                    value[~below & inside], d[~below & inside]
            bisect[rows] = (x_hi[rows] - x_lo[rows]) > 0.5 * width
        lo, hi = np.exp(x_lo), np.exp(x_hi)
        for i in above:
            if warms[i] is not None:
                mine = owner == i
                warms[i].update(signature=signatures[i], lo=lo[mine], hi=hi[mine],
                                d_lo=d_lo[mine], d_hi=d_hi[mine])
        upper = _value(d_hi, hi, w, q)[2]     # ≥ the maximum: hi ≥ the dual's root
        np.maximum.at(values, (owner, load), upper)
    return [p._finish(e, v) for p, e, v in zip(problems, energies, values)]
