"""Each branch of the safety rule, with a case built to land in it and a judgement of it that
does not rest on the product's own numbers: the simulation redone by another integrator (BDF
instead of Adams, a hundred times tighter) over several settle horizons, the arm's energy
from the paper's Appendix A, and the energy bound met by a witness: a configuration of the
arm, within the energy it has in the hole, whose wall force (SPEC §7's overhangs, written
here in numpy) exceeds the allowable.

The four branches: safe (every load within the allowable until in the hole, and the energy
left there allows no more later); unsafe (a simulated load over the allowable); not assessed
(the simulated loads within it, the energy left allowing more later); and not assessed for
a profile that never takes the peg below the chamfer."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import paper_m, paper_params
from scipy.optimize import brentq, minimize

from models.peg_hole import lift_up
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.safety import NOT_ASSESSED, SAFE, UNSAFE
from ocp.contact_plan.strategies import constant_speed_strategy
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task

SECOND = {"reltol": 1e-11, "method": "bdf"}   # the second judgement's integrator
HORIZONS = 4                                     # settle horizons it looks over


@functools.cache
def single(name: str, **second) -> InsertionTask:
    """The default task's case `name` alone, judged by the product's integrator or by
    `second`'s (a fresh task: nothing simulated is shared)."""
    from models.robot import DEFAULT_ROBOT, load_robot
    from models.scara import ScaraModel

    task = load_task()
    case = next(c for c in build_cases(task) if c.name == name)
    base = InsertionTask.of(ScaraModel(load_robot(DEFAULT_ROBOT)), task, [case])
    if not second:
        return base
    fresh = InsertionTask(base.model, base.cases, base.law, base.limits, base.height,
                          base.insertion_depth, base.v_max, base.a_max, base.workers, **second)
    fresh.rule.horizon *= HORIZONS
    return fresh


def judged(name: str, speed: float):
    """Case `name` at a constant speed: the rule's verdict, and the second judgement's (its
    full simulation over HORIZONS settle horizons, and that verdict)."""
    task = single(name)
    s = constant_speed_strategy(task, speed)
    again = single(name, **SECOND)
    return task.verdict(s.t, s.z), again.responses(s.t, s.z)[0], again.verdict(s.t, s.z), s


def test_a_slow_constant_speed_is_safe_and_stays_so_however_long_one_looks():
    """Case b at 0.5 mm/s: safe. BDF at 1e-11 finds the same peak (to 1e-4 of it) and the
    same verdict; over four settle horizons every simulated load stays under the bound, and
    the bound under 1."""
    verdict, r, again, _ = judged("b", 0.5e-3)
    assert verdict.status == SAFE and again.status == SAFE
    c, c2 = verdict.cases[0], again.cases[0]
    assert c2.peak_ratio == pytest.approx(c.peak_ratio, rel=1e-4)
    later = r.load_ratio[r.t > again.in_hole]
    assert r.t[-1] >= again.in_hole + 0.9 * again.horizon
    assert later.max() <= c2.bound.ratio <= 1.0


def test_a_fast_constant_speed_overloads_a_face():
    """Case a at 5 mm/s: unsafe, a normal force over its limit on the chamfer; BDF at 1e-11
    finds it over the allowable too, at the same instant (within a report step) and value
    (1e-4)."""
    verdict, r, again, _ = judged("a", 5e-3)
    assert verdict.status == UNSAFE and again.status == UNSAFE
    c, c2 = verdict.cases[0], again.cases[0]
    assert c.peak_ratio > 1.5 and c.peak_load.startswith("N ")
    assert c2.peak_ratio == pytest.approx(c.peak_ratio, rel=1e-4)
    assert abs(c2.peak_time - c.peak_time) <= 4e-6
    assert r.normal[r.t <= again.in_hole].max() > single("a").limits.normal_max


def hand_energy(r, model) -> float:
    """The arm's kinetic and spring energy and the walls' potential at the last sample of a
    response, from Appendix A's inertia matrix and SPEC §7's overhangs (not the product's)."""
    q, dq = r.x[-1, :3], r.x[-1, 3:]
    M = paper_m(np.asarray(model.robot.theta0) + q, paper_params(model.robot))
    return 0.5 * dq @ M @ dq + 0.5 * q @ model.K @ q + walls(r.case, model.J0 @ q, r)[0]


def walls(case, delta: np.ndarray, r) -> tuple[float, np.ndarray, float]:
    """The walls at the hand's deflection Δ (SPEC §7, both corners of each side, each with
    half the side's stiffness): their potential Σ ½ k (o₊ tan α)², each side's normal force
    k tan² α Σ o₊, and the corners' moment k tan² α (b/2) Σ ±o₊."""
    tan_a, b, c = case.tan_alpha, case.peg_width, case.clearance
    k = single(case.name).law.stiffness / 2.0
    d, s = case.misalignment, case.signs
    e = d[:2] - s[:2] * delta[:2]
    psi = d[2] - s[2] * delta[2]
    u = np.sign(psi) * lift_up(abs(psi), b, tan_a) / tan_a
    energy, normal, moment = 0.0, np.zeros(4), 0.0
    for side, (j, sigma) in enumerate(((0, 1), (0, -1), (1, 1), (1, -1))):
        for corner in (1.0, -1.0):
            o = max(sigma * e[j] - c + corner * u, 0.0)
            energy += 0.5 * k * (o * tan_a) ** 2
            normal[side] += k * tan_a**2 * o
            moment += k * tan_a**2 * (b / 2) * corner * s[2] * o
    return energy, normal, moment


def witness(case, model, energy: float, directions: int = 3000) -> float:
    """The largest load / allowable found at configurations the arm can reach with `energy`:
    U(Δ) = ½ Δᵀ C⁻¹ Δ + walls ≤ E along rays from U's minimum (U is convex, so each ray
    leaves the set once; bisection finds where). A lower bound on the rule's energy bound."""
    limits = single(case.name).limits
    Cinv = np.linalg.inv(model.J0 @ np.linalg.solve(model.K, model.J0.T))

    def potential(delta):
        return 0.5 * delta @ Cinv @ delta + walls(case, delta, None)[0]

    scale = np.array([1e-5, 1e-5, 1e-4])
    rest = minimize(lambda x: potential(x * scale) / energy, np.zeros(3), method="Nelder-Mead",
                    options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000}).x * scale
    rng = np.random.default_rng(7)
    best = 0.0
    for u in rng.normal(size=(directions, 3)):
        u = u / np.linalg.norm(u) * scale
        far = 1.0
        while potential(rest + far * u) < energy:
            far *= 2.0
        s = brentq(lambda x, u=u: potential(rest + x * u) - energy, 0.0, far, xtol=1e-12)
        _, normal, moment = walls(case, rest + s * u, None)
        best = max(best, normal.max() / limits.normal_max, abs(moment) / limits.tau_z)
    return best


def test_within_the_allowable_but_with_energy_for_more_later_is_not_assessed():
    """Case c at 1 mm/s: every simulated load until in the hole within the allowable (0.92),
    but the energy left in the arm there lets the walls push harder later (bound 1.06): not
    assessed, never safe. Independently: BDF finds the same peak; the energy at that instant
    from Appendix A is the rule's to 1e-6; and a configuration the arm can reach with it puts
    more than the allowable on a wall (the witness), at most the rule's bound."""
    verdict, r, again, _ = judged("c", 1e-3)
    assert verdict.status == NOT_ASSESSED and again.status == NOT_ASSESSED
    c, c2 = verdict.cases[0], again.cases[0]
    assert c.peak_ratio <= 1.0 < c.bound.ratio
    assert c2.peak_ratio == pytest.approx(c.peak_ratio, rel=1e-4)
    model = single("c").model
    k = int(np.searchsorted(r.t, again.in_hole))
    at_hole = type(r)(**{**r.__dict__, "x": r.x[:k + 1]})
    E = hand_energy(at_hole, model)
    assert E == pytest.approx(c2.bound.energy, rel=1e-6)
    found = witness(r.case, model, E)
    assert 1.0 < found <= c2.bound.ratio * (1 + 1e-6)


def test_a_profile_that_never_takes_the_peg_below_the_chamfer_is_not_assessed():
    """Case a driven halfway down its chamfer and held there: the loads are within the
    allowable, but the peg never enters the hole, so the rule cannot say what the walls do
    later: not assessed, with that reason."""
    task = single("a")
    h = task.chamfer_end
    t = np.linspace(0.0, 0.05, 51)
    z = np.minimum(t / 0.05, 1.0) * 0.5 * h
    assert z.max() < h
    verdict = task.verdict(t, z)
    assert verdict.status == NOT_ASSESSED
    assert "not simulated below the chamfer" in verdict.reason
    assert verdict.cases[0].peak_ratio <= 1.0
