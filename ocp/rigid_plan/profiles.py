"""Insertion profiles against the cases' allowable insertion (Section 3.2, SPEC §3–4).

The crossing rule (one definition, used everywhere): case i constrains the insertion from
t = 0 up to and including τ_i, the first time z reaches the case's depth h_i; so
min(z, h_i) ≤ g_i(t) for t ≤ τ_i and, once the peg is in the hole, nothing.

The min-curve is the largest non-decreasing z ≤ H obeying that rule against every case's
response. With E(t) = min over uncrossed j of g_j(t), z(t) = inf over s ≥ t of E(s), and
the crossing times are a fixed point: τ_i is the first time g_i ≥ h_i after every other case
has let z reach h_i (the last time before τ_j at which g_j < h_i). Crossing times are found
by bisection on the integrator's states between samples, not on the sampling grid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from models.errors import InfeasibleError
from models.scara import ScaraModel
from models.simulation import ROOT_XTOL, LoadHistory, Response, bisect_switch, simulator_for
from ocp.problem.cases import Case


@dataclass
class CaseResponse:
    """One case's deflection history under its loads and its allowable insertion g_i(t).

    `delta` is the peg's deflection, [Δ, Δ̇]: the hand's, plus the gripper's give under the
    load acting at each sample (none for a rigid gripper)."""

    case: Case
    model: ScaraModel
    response: Response
    delta: np.ndarray = field(init=False)
    g: np.ndarray = field(init=False)
    _held: dict = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        r = self.response
        J0 = self.model.J0      # Δ = J_H(θ0) q and its rate (`ScaraModel.deflection`)
        self.delta = np.hstack([r.x[:, :3] @ J0.T, r.x[:, 3:] @ J0.T])
        self.delta[:, :3] = self.model.peg_deflection(self.delta[:, :3], self._load(r.t))
        self.g = self.case.allowable_insertion(self.delta[:, :3])

    def _load(self, t: np.ndarray | float) -> np.ndarray:
        """The load acting at t (right-continuous; the last piece held)."""
        r = self.response
        k = np.clip(np.searchsorted(r.t, t, side="right") - 1, 0, len(r.w) - 1)
        return r.w[k]

    @property
    def t(self) -> np.ndarray:
        return self.response.t

    def g_at(self, t: float) -> float:
        j = np.searchsorted(self.t, t)
        if j < len(self.t) and abs(self.t[j] - t) < 1e-15:
            return float(self.g[j])
        return float(self.g_on(np.array([t]))[0])

    def g_on(self, t: np.ndarray) -> np.ndarray:
        """g at many times between samples (the dense output's states)."""
        x = self.response.states_at(t)
        delta = (self.model.J0 @ x[:, :3].T).T
        return self.case.allowable_insertion(self.model.peg_deflection(delta, self._load(t)))

    def g_inside(self, j: int) -> Callable[[np.ndarray], np.ndarray]:
        """`g_on` for times inside the sample interval [t_j, t_j+1] only (a bisection's
        bracket): the interval's cubic and its load, found once."""
        states, w = self.response.interval_states(j), self.response.w[min(j, len(self.response.w) - 1)]
        J0, case, model = self.model.J0, self.case, self.model

        def g(t: np.ndarray) -> np.ndarray:
            delta = (J0 @ states(t)[:, :3].T).T
            return case.allowable_insertion(model.peg_deflection(delta, w))

        return g

    def first_reach(self, level: float, t_from: float = 0.0) -> float | None:
        """The first t ≥ t_from with g(t) ≥ level (g there is ≥ level, not just close)."""
        if self.g_at(t_from) >= level:
            return t_from
        later = np.flatnonzero((self.t > t_from) & (self.g >= level))
        if later.size == 0:
            return None
        j = later[0]
        g = self.g_inside(j - 1)
        return bisect_switch(lambda s: g(s) >= level, max(self.t[j - 1], t_from), self.t[j])

    def last_below(self, level: float, t_until: float) -> float:
        """sup{s < t_until : g(s) < level}: how long this case holds z below `level`
        (remembered: the min-curve's fixed point asks the same question again)."""
        key = (level, t_until)
        if key not in self._held:
            self._held[key] = self._last_below(level, t_until)
        return self._held[key]

    def _last_below(self, level: float, t_until: float) -> float:
        if self.g_at(t_until) < level:
            return t_until
        below = np.flatnonzero((self.t < t_until) & (self.g < level))
        if below.size == 0:   # g ≥ level from t = 0 on (a compliant gripper's instant give)
            return float(self.t[0])
        j = below[-1]
        g = self.g_inside(j)
        return bisect_switch(lambda s: g(s) >= level, self.t[j], min(self.t[j + 1], t_until))

    def overshoot(self, t_until: float) -> dict[str, float]:
        """Largest travel past alignment, s_j Δ_j − d_j ≥ 0, per misaligned direction, t ≤ τ_i."""
        keep = self.t <= t_until
        out = {}
        for j, name in enumerate(("x", "y", "theta")):
            if self.case.misalignment[j] > 0.0:
                past = self.case.signs[j] * self.delta[keep, j] - self.case.misalignment[j]
                out[name] = float(max(0.0, past.max()))
        return out


def respond(model: ScaraModel, case: Case, loads: LoadHistory, t: np.ndarray) -> CaseResponse:
    """Simulate a case from rest at θ0 under a load history, sampled on t."""
    return CaseResponse(case, model, simulator_for(model).simulate(np.zeros(6), loads, t))


def step_crossings(model: ScaraModel, cases: list[Case], dt: float,
                   chunk: float = 0.01) -> tuple[list[CaseResponse], list[float]]:
    """Step responses long enough for every case to cross, and their crossing times t_i.

    A case that has not crossed within four periods of the slowest mode never will under a
    step: that is an InfeasibleError naming the case, the misalignment and the largest
    deflection the allowable loads produced.
    """
    t_max = 4 * 2 * np.pi / model.natural_frequencies().min()

    def run(which: list[Case], horizon: float, step: float = dt
            ) -> tuple[list[CaseResponse], list]:
        t = np.linspace(0.0, horizon, int(round(horizon / step)) + 1)
        # cases with the same load step share one simulation (c and d, f, g and h by default)
        simulated: dict[bytes, Response] = {}
        for c in which:
            key = np.asarray(c.load_step, float).tobytes()
            if key not in simulated:
                simulated[key] = simulator_for(model).simulate(
                    np.zeros(6), LoadHistory.step(c.load_step, horizon), t)
        rs = [CaseResponse(c, model, simulated[np.asarray(c.load_step, float).tobytes()])
              for c in which]
        return rs, [r.first_reach(r.case.depth) for r in rs]

    responses, crossings = run(cases, chunk)
    if all(c is not None for c in crossings):
        return responses, crossings
    # the cases not crossed yet, once over the longest horizon and sampled 5x coarser (only
    # whether and about when they cross is asked; the dense output refines between samples):
    # infeasible, or the horizon (doubling from `chunk`) every case needs, for all cases on
    # the export grid
    late = [c for c, tc in zip(cases, crossings) if tc is None]
    far, far_crossings = run(late, t_max, 5 * dt)
    if any(tc is None for tc in far_crossings):
        raise InfeasibleError(_never_crosses(far, far_crossings, t_max))
    horizon = chunk
    while horizon < max(far_crossings) and horizon < t_max:
        horizon = min(2 * horizon, t_max)
    return run(cases, horizon)


def _never_crosses(responses: list[CaseResponse], crossings: list, horizon: float) -> str:
    names, shown = ("dx", "dy", "dθz"), ("mm", "mm", "mrad")
    parts = []
    for r, tc in zip(responses, crossings):
        if tc is not None:
            continue
        c = r.case
        reach = (c.signs * r.delta[:, :3]).max(axis=0)
        short = [j for j in range(3) if c.misalignment[j] > 0 and reach[j] < c.misalignment[j]]
        if short:
            j = short[0]
            parts.append(f"case {c.name}: the misalignment {names[j]} = "
                         f"{c.misalignment[j] * 1e3:.4g} {shown[j]} is larger than the largest "
                         f"deflection {max(reach[j], 0) * 1e3:.4g} {shown[j]} its allowable loads "
                         f"produce within {horizon * 1e3:.0f} ms")
        else:
            parts.append(f"case {c.name}: each misaligned direction is corrected at some time, "
                         "but never all at once: the allowable insertion peaks at "
                         f"{r.g.max() * 1e6:.4g} µm, short of the depth {c.depth * 1e6:.4g} µm, "
                         f"within {horizon * 1e3:.0f} ms")
    return "; ".join(parts)


@dataclass
class MinCurve:
    """The largest admissible insertion for given case responses (SPEC §4)."""

    crossings: list[float]   # τ_i
    T: float                 # the time every case has crossed
    H: float

    def sample(self, responses: list[CaseResponse], t: np.ndarray) -> np.ndarray:
        """z on a grid that holds the responses' samples (t ≤ τ_j counts j as uncrossed)."""
        E = np.full(len(t), self.H)
        for r, tau in zip(responses, self.crossings):
            g = np.array([r.g_at(s) for s in t]) if not _same_grid(r.t, t) else r.g
            E = np.where(t <= tau, np.minimum(E, g), E)
        z = np.minimum.accumulate(E[::-1])[::-1]
        return np.where(t > self.T, self.H, np.minimum(z, self.H))


def _same_grid(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a, b)


def min_curve(responses: list[CaseResponse], H: float, max_iter: int = 100) -> MinCurve:
    """The fixed point of the crossing times and the time T the whole crossing ends."""
    depths = [r.case.depth for r in responses]
    tau = []
    for r, h in zip(responses, depths):
        t0 = r.first_reach(h)
        if t0 is None:
            raise InfeasibleError(f"case {r.case.name}: g never reaches the depth "
                                  f"{h * 1e6:.4g} µm within {r.t[-1] * 1e3:.3g} ms")
        tau.append(t0)
    for _ in range(max_iter):
        changed = False
        for i, (r, h) in enumerate(zip(responses, depths)):
            held = max(rj.last_below(h, tj) for rj, tj in zip(responses, tau))
            if held > tau[i] + ROOT_XTOL:
                later = r.first_reach(h, held)
                if later is None:
                    raise InfeasibleError(f"case {r.case.name}: the other cases hold the "
                                          f"insertion below its depth until {held * 1e3:.4g} ms, "
                                          "after which it never crosses")
                tau[i], changed = later, True
        if not changed:
            break
    T = max(rj.last_below(H, tj) for rj, tj in zip(responses, tau))
    # times within the root tolerance of each other are one event (the later): a sample
    # grid would otherwise get an interval of 1e-13 s between them
    events = [*tau, T]
    tau = [max(s for s in events if abs(s - t) <= ROOT_XTOL) for t in tau]
    T = max(s for s in events if abs(s - T) <= ROOT_XTOL)
    return MinCurve(crossings=tau, T=max(T, max(tau)), H=H)


def crossing_check(t: np.ndarray, z: np.ndarray, g: np.ndarray, depths: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per case, the largest violation of the crossing rule and the crossing time τ_i.

    g has shape (n_cases, len(t)). Violation: max over samples k ≤ κ_i of min(z_k, h_i) − g_ik,
    κ_i the first sample with z ≥ h_i; a case that never crosses counts as violated by h_i − z.
    """
    viol = np.empty(len(depths))
    tau = np.empty(len(depths))
    for i, h in enumerate(depths):
        above = np.flatnonzero(z >= h)
        k = above[0] if above.size else len(t) - 1
        viol[i] = np.max(np.minimum(z[:k + 1], h) - g[i, :k + 1])
        if not above.size:
            viol[i] = max(viol[i], h - z[-1])
        tau[i] = t[k]
    return viol, tau


def constant_speed(t: np.ndarray, H: float, T: float) -> np.ndarray:
    """z = H t / T, the conventional profile with the min-curve's crossing time."""
    return np.minimum(H * t / T, H)


def export_grid(ends: list[float], dt: float, refine: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """The sample grid (every dt, plus each profile's end time) and the verification grid
    (each sample interval split in `refine`)."""
    t_end = max(ends) + dt
    t = np.unique(np.r_[np.arange(0.0, t_end + dt / 2, dt), ends])
    return t, split_intervals(t, refine)


def split_intervals(t: np.ndarray, refine: int) -> np.ndarray:
    """Each interval of the increasing grid t split into `refine` equal parts, both ends kept:
    the points np.linspace(a, b, refine + 1) gives on each, to the bit (a + k (b − a)/refine)."""
    a = t[:-1, None]
    step = (t[1:] - t[:-1])[:, None] / refine
    return np.r_[(np.arange(refine)[None, :] * step + a).ravel(), t[-1]]


def make_admissible(t: np.ndarray, z: np.ndarray, fine: np.ndarray, g_fine: np.ndarray,
                    depths: np.ndarray, pinned_times: list[float], tol: float = 1e-13,
                    max_iter: int = 200) -> np.ndarray:
    """Lower samples until the linear interpolation obeys the crossing rule on `fine`.

    Where a chord cuts a curve its free end(s) are lowered by the excess, then the samples
    are made non-decreasing again. Samples at the crossing times (where the min-curve jumps
    up as a case drops out) and from the end of the crossing on are pinned: lowering them
    would delay a crossing and move the jump into the next chord.
    """
    z = z.copy()
    left = np.clip(np.searchsorted(t, fine, side="right") - 1, 0, len(t) - 2)
    s = (fine - t[left]) / (t[left + 1] - t[left])
    pinned = np.isin(t, pinned_times) | (t >= max(pinned_times))
    for _ in range(max_iter):
        zf = np.interp(fine, t, z)
        excess = np.full(len(fine), -np.inf)
        for i, h in enumerate(depths):
            above = np.flatnonzero(zf >= h)
            k = above[0] if above.size else len(fine) - 1
            excess[:k + 1] = np.maximum(excess[:k + 1],
                                        np.minimum(zf[:k + 1], h) - g_fine[i, :k + 1])
        bad = np.flatnonzero(excess > tol)
        if bad.size == 0:
            return z
        # per sample, the largest lowering any cut asks of it (not their sum)
        m, frac, e = left[bad], s[bad], excess[bad]
        free_m, free_n = ~pinned[m], ~pinned[m + 1]
        at_m = (frac < 1e-9) & free_m                        # the cut at sample m itself
        at_n = ~at_m & (frac > 1 - 1e-9) & free_n            # at sample m + 1 itself
        both = ~at_m & ~at_n & free_m & free_n               # inside: both ends by e
        only_m = ~at_m & ~at_n & ~both & free_m              # one end free: it goes further
        only_n = ~at_m & ~at_n & ~both & ~free_m & free_n
        stuck = ~(at_m | at_n | both | only_m | only_n)
        if stuck.any():
            k = np.flatnonzero(stuck)[0]
            raise RuntimeError(f"the chord {t[m[k]]:.6g}–{t[m[k] + 1]:.6g} s between two "
                               f"pinned samples violates the crossing rule by {e[k]:.3g} m")
        lower = np.zeros(len(z))
        np.maximum.at(lower, m[at_m | both], e[at_m | both])
        np.maximum.at(lower, m[at_n | both] + 1, e[at_n | both])
        np.maximum.at(lower, m[only_m], e[only_m] / (1.0 - frac[only_m]))
        np.maximum.at(lower, m[only_n] + 1, e[only_n] / frac[only_n])
        z -= lower
        z = np.maximum(np.minimum.accumulate(z[::-1])[::-1], 0.0)
    raise RuntimeError("could not make the sampled profile admissible")


def insertion_below(t: np.ndarray, z_cap: np.ndarray, H: float, v_max: float = np.inf,
                    a_max: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The largest double-integrator insertion on a grid below z_cap that ends at H (an LP),
    or None if there is none.

    Maximises Σ z_k subject to z_k ≤ z_cap_k (0 < k < N), z_N = H, z_0 = v_0 = 0,
    0 ≤ v ≤ v_max, |u| ≤ a_max and the exact double-integrator update with
    piecewise-constant acceleration u_k on [t_k, t_k+1].
    """
    from scipy.optimize import linprog  # here: the LP is the only user of scipy.optimize
    from scipy.sparse import coo_matrix

    N = len(t) - 1
    h = np.diff(t)
    # scaled by the grid step so that every coefficient is of order one: scaled by the
    # horizon, u's coefficients were 1e-6 and HiGHS stalled for minutes on some of these LPs
    step = float(np.median(h))
    zs, vs, us = H, H / step, H / step**2
    iz, iv, iu = np.arange(N + 1), N + 1 + np.arange(N + 1), 2 * (N + 1) + np.arange(N)
    k = np.arange(N)
    # (z_{k+1} − z_k − h v_k − h²/2 u_k)/zs = 0 and (v_{k+1} − v_k − h u_k)/vs = 0
    rows = np.r_[k, k, k, k, N + k, N + k, N + k]
    cols = np.r_[iz[k + 1], iz[k], iv[k], iu[k], iv[k + 1], iv[k], iu[k]]
    vals = np.r_[np.ones(N), -np.ones(N), -h * vs / zs, -h**2 / 2 * us / zs,
                 np.ones(N), -np.ones(N), -h * us / vs]
    A = coo_matrix((vals, (rows, cols)), shape=(2 * N, 3 * N + 2)).tocsr()
    big = 1e9
    bounds = np.array([(0.0, 0.0)] + [(0.0, max(c, 0.0) / zs) for c in z_cap[1:-1]]
                      + [(1.0, 1.0)] + [(0.0, 0.0)] + [(0.0, min(v_max / vs, big))] * N
                      + [(-min(a_max / us, big), min(a_max / us, big))] * N)
    cost = np.r_[-np.ones(N + 1), np.zeros(2 * N + 1)]
    for method in ("highs", "highs-ipm"):
        res = linprog(cost, A_eq=A, b_eq=np.zeros(2 * N), bounds=bounds, method=method)
        if not res.success:
            return None
        # HiGHS can report optimal for a solution whose unscaled residuals exceed its
        # tolerances by orders of magnitude (seen: 2.5e-4 of H); such a solution is refused
        x = res.x
        residual = max(np.abs(A @ x).max(), np.max(bounds[:, 0] - x), np.max(x - bounds[:, 1]))
        if residual <= 1e-7:   # HiGHS's own feasibility tolerance, on rows of order one
            break
    else:
        raise RuntimeError(f"the insertion LP was solved only to {residual:.1e} (scaled)")
    return x[iz] * zs, x[iv] * vs, x[iu] * us


def limited_profile(t: np.ndarray, z_cap: np.ndarray, fine: np.ndarray, g_fine: np.ndarray,
                    depths: np.ndarray, H: float, v_max: float, a_max: float,
                    tol: float = 1e-13, max_iter: int = 50) -> tuple[np.ndarray, float]:
    """The baseline under z-axis limits: the earliest-crossing double integrator below z_cap,
    the largest one (in Σ z_k) among those, made to obey the crossing rule on `fine`.

    Below the min-curve is not enough: a slower insertion keeps a case constraining longer,
    where its curve may lie below the min-curve. So the caps are lowered where the check
    fails and the LP is solved again. Returns the samples and the crossing time.

    The LP runs on the uniform samples only: the extra samples at the min-curve's crossing
    times make intervals so short that the LP's feasibility tolerance, divided by their
    length squared, shows up as an acceleration. The result is read back on all of t.
    """
    t_all = t
    dt = np.median(np.diff(t))
    uniform = np.abs(t / dt - np.round(t / dt)) < 1e-6
    uniform[-1] = True
    t, z_cap = t[uniform], z_cap[uniform]
    cap = np.minimum(z_cap, H)
    reach = np.flatnonzero(cap >= H * (1 - 1e-12))
    lo = int(reach[0]) if reach.size else len(t) - 1

    def feasible(k: int) -> bool:
        return insertion_below(t[:k + 1], cap[:k + 1], H, v_max, a_max) is not None

    for _ in range(max_iter):
        # the first end sample at which the LP is feasible: caps only fall from one pass to
        # the next, so it never moves earlier; bracket it by doubling, then bisect
        step, hi = 1, lo
        while not feasible(hi):
            if hi == len(t) - 1:
                raise InfeasibleError(
                    f"the z-axis limits (v_max {v_max:g} m/s, a_max {a_max:g} m/s²) cannot "
                    f"reach H = {H * 1e6:.3f} µm below the min-curve within "
                    f"{t[-1] * 1e3:.3f} ms")
            lo, hi = hi + 1, min(hi + step, len(t) - 1)
            step *= 2
        while lo < hi:
            mid = (lo + hi) // 2
            if feasible(mid):
                hi = mid
            else:
                lo = mid + 1
        z, _, _ = insertion_below(t[:lo + 1], cap[:lo + 1], H, v_max, a_max)
        z = np.r_[z, np.full(len(t) - lo - 1, H)]
        zf = np.interp(fine, t, z)
        excess = np.zeros(len(fine))
        for i, h in enumerate(depths):
            above = np.flatnonzero(zf >= h)
            k = above[0] if above.size else len(fine) - 1
            excess[:k + 1] = np.maximum(excess[:k + 1], np.minimum(zf[:k + 1], h) - g_fine[i, :k + 1])
        bad = np.flatnonzero(excess > tol)
        if bad.size == 0:
            return np.interp(t_all, t, z), float(t[lo])
        # lower the caps of both samples around every cut by its excess
        left = np.clip(np.searchsorted(t, fine[bad], side="right") - 1, 0, len(t) - 2)
        for j, e in zip(left, excess[bad]):
            cap[j] = min(cap[j], z[j] - e)
            cap[j + 1] = min(cap[j + 1], z[j + 1] - e)
    raise RuntimeError("could not make the limited profile obey the crossing rule")
