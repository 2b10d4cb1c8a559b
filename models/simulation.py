"""Responses of the compliant robot to contact loads given in {H} (Section 3.1).

CasADi's CVODES (Adams–Moulton, Newton, tolerances 1e-11 relative on states scaled to order
one) integrates the equations of motion (not stiff under constant loads: Adams' high orders
are faster and more accurate than BDF here, MODEL.md §8); the paper used a 5th-order
Runge–Kutta–Verner method (ERRATA 9). Loads are piecewise constant in time: a step is one
piece, an optimiser's load history is one piece per interval. Between samples the state is
refined by integrating from each constant-load run of samples by the cubic Hermite
interpolant of the states and their rates (`Response.state_at`, scipy's CubicHermiteSpline),
which is what root-finding on crossings uses: on the 10 µs export grid its error is
(ω h)⁴/384 of a mode's amplitude, 1e-8 for the 709 Hz wrist mode and 7e-14 for the arm's,
below what the crossing times resolve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from models.compiled import Columns, Direct
from models.scara import ScaraModel, robot_numbers, robot_ode

if TYPE_CHECKING:
    from scipy.interpolate import CubicHermiteSpline

RELTOL = 1e-11
ABSTOL = 1e-13  # on states scaled to order one
ROOT_XTOL = 1e-12  # s: event times are located well inside the 1e-9 s the spec asks


def state_scale(model: ScaraModel) -> np.ndarray:
    """Typical magnitudes of q and q̇ (rad, rad/s) for a 25 N, 0.5 N m load."""
    q = np.abs(np.linalg.solve(model.K, model.J0.T @ np.array([25.0, 25.0, 0.5]))).max()
    omega = model.natural_frequencies().min()
    return np.r_[np.full(3, q), np.full(3, q * omega)]


class Simulator:
    """Integrates one ODE `ode(x, w)` under piecewise-constant loads.

    `simulate` integrates over an output grid, piece by piece of constant load;
    `flow(x0, w, dt)` is the state after dt under a constant load, for refining between
    samples.
    """

    def __init__(self, ode: ca.Function, x_scale: np.ndarray, reltol: float = RELTOL,
                 compiled: tuple[ca.Function, np.ndarray] | None = None):
        """`compiled`: the same ode as a compiled family f(x, w, r) and the numbers r that
        make it `ode` (`models.scara.robot_ode`, `robot_numbers`), integrated instead of
        `ode` through CasADi's virtual machine (the same equations, a third of the time)."""
        self.ode = ode
        self.x_scale = np.asarray(x_scale, float)
        self.numbers = None if compiled is None else np.asarray(compiled[1], float)
        n_x, n_w = ode.size1_in(0), ode.size1_in(1)
        sym = ca.SX if compiled is None else ca.MX    # a compiled Function takes MX only
        xs = sym.sym("xs", n_x)
        w = sym.sym("w", n_w)
        dt = sym.sym("dt")
        S = ca.DM(self.x_scale)
        if compiled is None:
            rhs = ode(S * xs, w) / S
        else:
            rhs = compiled[0](S * xs, w, ca.DM(self.numbers)) / S
            self._rates = Columns(compiled[0], shared=[1, 2], batch=256)
        self._opts = {"reltol": reltol, "abstol": ABSTOL * reltol / RELTOL, "max_num_steps": 500000,
                      "linear_multistep_method": "adams"}
        # time scaled by dt so that one integrator serves any interval length
        self._flow = ca.integrator("flow", "cvodes",
                                   {"x": xs, "p": ca.vertcat(w, dt), "ode": dt * rhs},
                                   0.0, 1.0, self._opts)
        self._flow_dae = {"x": xs, "p": ca.vertcat(w, dt), "ode": dt * rhs}
        self._grids: dict[int, Direct] = {}
        self._maps: dict[int, ca.Function] = {}

    def rates(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """ode(x, w) at many states under one load, (len(x), n_x); the mapped function is
        kept per length (every case of a point asks for the same lengths)."""
        if self.numbers is not None:
            return self._rates(x, w, self.numbers)[0]
        n = len(x)
        if n not in self._maps:
            self._maps[n] = self.ode.map(n)
        return np.array(self._maps[n](x.T, np.repeat(w[:, None], n, axis=1))).T

    def flow(self, x0: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
        if dt <= 0.0:
            return np.asarray(x0, float).copy()
        out = self._flow(x0=np.asarray(x0) / self.x_scale, p=np.r_[w, dt])["xf"]
        return np.array(out).ravel() * self.x_scale

    def _uniform(self, n: int) -> Direct:
        """n equally spaced outputs of one constant-load interval (time scaled to [0, 1]):
        (x0, [w, dt]) -> the scaled states (n_x, n), called on numpy memory."""
        if n not in self._grids:
            tout = list(np.linspace(0.0, 1.0, n + 1)[1:])
            flow = ca.integrator(f"uniform{n}", "cvodes", self._flow_dae, 0.0, tout, self._opts)
            x0, p = (ca.MX.sym(k, flow.size1_in(k)) for k in ("x0", "p"))
            self._grids[n] = Direct(ca.Function(f"uniform{n}_states", [x0, p],
                                                [flow(x0=x0, p=p)["xf"]]))
        return self._grids[n]

    def trajectory(self, x0: np.ndarray, w: np.ndarray, dt: float, n: int) -> np.ndarray:
        """States at dt·j/n, j = 1..n, under a constant load (shape (n, n_x))."""
        out = self._uniform(n)(np.asarray(x0) / self.x_scale, np.r_[w, dt])[0]
        return out.T * self.x_scale

    def simulate(self, x0: np.ndarray, loads: LoadHistory, t: np.ndarray) -> Response:
        """Response on the grid t (sorted; load breakpoints inside the span are added).

        The integration restarts at every load breakpoint (CVODES does not step across a
        discontinuity reliably); within a piece, each run of equally spaced samples is one
        CVODES call.
        """
        t = np.asarray(t, float)
        inner = loads.t[(loads.t > t[0]) & (loads.t < t[-1])]
        t = np.unique(np.r_[t, inner])
        w = loads.at(t[:-1])
        x = np.empty((len(t), len(x0)))
        x[0] = x0
        piece = np.r_[0, np.flatnonzero(np.any(w[1:] != w[:-1], axis=1)) + 1, len(t) - 1]
        for a, b in zip(piece[:-1], piece[1:]):
            j = a
            while j < b:  # runs of equal spacing from sample j
                d = t[j + 1] - t[j]
                k = j + 1
                while k < b and abs((t[k + 1] - t[k]) - d) <= 1e-9 * d:
                    k += 1
                x[j + 1:k + 1] = self.trajectory(x[j], w[j], t[k] - t[j], k - j)
                j = k
        return Response(t=t, x=x, w=w, simulator=self)


@dataclass
class LoadHistory:
    """Loads w[k] (rows [Fx, Fy, τz] in {H}, N and N m) acting on [t[k], t[k+1])."""

    t: np.ndarray
    w: np.ndarray

    @classmethod
    def step(cls, w: np.ndarray, duration: float) -> LoadHistory:
        return cls(t=np.array([0.0, duration]), w=np.asarray(w, float)[None, :])

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """The load acting at time(s) t (the last piece is held beyond the end)."""
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.w) - 1)
        return self.w[k]


@dataclass
class Response:
    """A simulated history: states x[j] at t[j]; w[j] acts on [t[j], t[j+1])."""

    t: np.ndarray
    x: np.ndarray
    w: np.ndarray
    simulator: Simulator
    _dense: dict = field(default_factory=dict, repr=False, compare=False)

    def state_at(self, t: float) -> np.ndarray:
        """The state at any time in the span: the cubic Hermite interpolant of the samples
        and their rates within the run of constant load that holds t."""
        return self.states_at(np.array([t]))[0]

    def states_at(self, t: np.ndarray) -> np.ndarray:
        """`state_at` at many times, (len(t), n_x)."""
        t = np.asarray(t, float)
        j = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        runs = np.searchsorted(self._run_starts(), j, side="right") - 1
        out = np.empty((len(t), self.x.shape[1]))
        for k in np.unique(runs):
            pick = runs == k
            out[pick] = self._dense_piece(int(self._run_starts()[k]))(t[pick])
        return out

    def interval_states(self, j: int) -> Callable[[np.ndarray], np.ndarray]:
        """`states_at` for times inside the sample interval [t_j, t_j+1] only, without
        locating each time again (a bisection's bracket asks some 150 times in one interval):
        the interval's cubic, evaluated term by term as scipy's PPoly does, to the bit."""
        spline = self._dense_piece(j)
        i = j - int(self._run_starts()[np.searchsorted(self._run_starts(), j, side="right") - 1])
        c, start = spline.c[:, i, :], spline.x[i]

        def at(t: np.ndarray) -> np.ndarray:
            s = (np.asarray(t, float) - start)[:, None]
            return ((c[3] + c[2] * s) + c[1] * (s * s)) + c[0] * (s * s * s)

        return at

    def _dense_piece(self, j: int) -> CubicHermiteSpline:
        """The interpolant of the constant-load run holding interval j, built on first use
        (the rates at its ends under the run's own load: at a load step they jump)."""
        start = self._run_starts()
        k = int(np.searchsorted(start, j, side="right") - 1)
        if k not in self._dense:
            # imported here: scipy.interpolate is a tenth of a second that a command which
            # never refines a response (--help, a bad input) should not pay
            from scipy.interpolate import CubicHermiteSpline

            a, b = start[k], (start[k + 1] if k + 1 < len(start) else len(self.w))
            x = self.x[a:b + 1]
            rates = self.simulator.rates(x, self.w[a])
            self._dense[k] = CubicHermiteSpline(self.t[a:b + 1], x, rates, axis=0)
        return self._dense[k]

    def _run_starts(self) -> np.ndarray:
        if "starts" not in self._dense:
            change = np.flatnonzero(np.any(self.w[1:] != self.w[:-1], axis=1)) + 1
            self._dense["starts"] = np.r_[0, change]
        return self._dense["starts"]


def step_response(model: ScaraModel, w: np.ndarray, t: np.ndarray,
                  linear: bool = False) -> Response:
    """The robot at rest at θ0 under a load step w applied at t = 0 (Section 3.1)."""
    sim = simulator_for(model, linear)
    return sim.simulate(np.zeros(6), LoadHistory.step(w, float(t[-1])), t)


def simulator_for(model: ScaraModel, linear: bool = False) -> Simulator:
    """One simulator per model (and per linearisation), kept on the model and reused."""
    cache = model.__dict__.setdefault("_simulators", {})
    if linear not in cache:
        cache[linear] = Simulator(model.ode_linear if linear else model.ode, state_scale(model),
                                  compiled=(robot_ode(linear), robot_numbers(model)))
    return cache[linear]


def bisect_switch(reached, a: float, b: float, points: int = 32) -> float:
    """The first switch of a predicate false at a and true at b, to ROOT_XTOL; returns a
    time at which it holds. `reached` takes an array of times and returns an array of
    bools: each round evaluates it at `points` times inside the bracket and keeps the
    interval before the first true one (5 rounds from 10 µs to 1e-12 s, instead of 24
    bisections). Not Brent: the allowable insertion is capped at the depth, so g − h is
    flat zero past a crossing and a sign-change method would stop at the bracket end."""
    while b - a > ROOT_XTOL:
        inside = np.linspace(a, b, points + 2)[1:-1]
        hit = np.flatnonzero(np.asarray(reached(inside), bool))
        if hit.size:
            k = hit[0]
            a, b = (inside[k - 1] if k > 0 else a), inside[k]
        else:
            a = inside[-1]
    return float(b)
