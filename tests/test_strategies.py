"""Whole insertion strategies: the closed-form approach, checked by integrating its
acceleration, and the safe heuristics under the compliant contact, checked at the edge of
safety by independent simulations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from models.contact_stepper import CASE_MEMO, ContactStepper
from models.errors import InfeasibleError
from models.processes import Forked
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import approach_time, in_hole_move
from ocp.contact_plan.strategies import (
    cap_edge,
    constant_speed_strategy,
    edge_of_safety,
    largest_safe_cap,
    largest_safe_speed,
    speed_capped,
    speed_edge,
    stop_and_cross_strategy,
    verdict,
)
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.7, 1.0])
@pytest.mark.parametrize("height", [0.025, 0.004])      # with a cruise at v_max, and without
def test_approach_time_is_the_bang_bang_move(height, fraction):
    """Accelerate at a_max, cruise at v_max if reached, decelerate to v_c: integrated
    numerically, the move covers the height and ends at v_c (any v_c up to the largest
    reachable, min(v_max, √(2 a h)))."""
    v_max, a = 0.5, 10.0
    v_c = fraction * min(v_max, np.sqrt(2 * a * height))
    T = approach_time(v_c, height, v_max, a)
    peak = min(v_max, np.sqrt((2 * a * height + v_c**2) / 2))
    t1, t3 = peak / a, (peak - v_c) / a
    t2 = T - t1 - t3
    assert t2 >= -1e-15

    def accel(t: float) -> float:
        return a if t < t1 else (0.0 if t < t1 + t2 else -a)
    sol = solve_ivp(lambda t, x: [x[1], accel(t)], (0, T), [0.0, 0.0], rtol=1e-12, atol=1e-15,
                    max_step=T / 5000)
    assert sol.y[0, -1] == pytest.approx(height, rel=1e-6)
    assert sol.y[1, -1] == pytest.approx(v_c, abs=1e-6)


@pytest.mark.parametrize("edge", [5e-6, 3e-5, 9.2e-4, 0.2, 0.45, 2.0])
def test_edge_of_safety_is_the_same_bracketed_from_the_top(edge):
    """A peak that grows with the speed, (v / edge)², safe up to `edge` exactly: bisecting
    the lattice from a top speed finds the same bracket as the walk up from the start, so
    the same edge to the bit, with less simulated time (∝ Σ 1/v) where the edge lies between
    the two; it lies on the safe side within the tolerance, and an edge below start / 1.5^6
    is infeasible, either way; an edge above the top answers the top."""
    asked = []

    def peak(v: float) -> float:
        asked.append(v)
        return (v / edge) ** 2

    def found(top: float | None) -> float:
        return edge_of_safety(peak, 1e-4, 1e-2, "in the test", top)

    if edge < 1e-4 / 1.5**6:
        for top in (None, 0.5):
            with pytest.raises(InfeasibleError):
                found(top)
        return
    up = found(None)
    assert found(np.inf) == up          # no finite top: the walk up from the start
    asked.clear()
    up = found(None)
    walked = sum(1 / v for v in asked)
    asked.clear()
    down = found(0.5)
    if edge > 0.5:      # safe up to the top: the top is the answer, nothing asked above it
        assert down == 0.5 and max(asked) == 0.5
        return
    assert down == up
    # Brent's root within rtol = 1 %, stepped once by 1 − 2 rtol if it lies above: within 2 %
    assert edge * (1 - 2e-2) <= down <= edge
    if 1e-4 < edge < 0.5:
        assert sum(1 / v for v in asked) < walked


@pytest.mark.parametrize("v0", [0.0, 1e-3, 0.1, 0.3])
@pytest.mark.parametrize("distance", [5e-3, 0.05])     # without and with a cruise at v_max
def test_in_hole_move_is_the_bang_bang_move(distance, v0):
    """From v0, accelerate at a_max (if below the peak), cruise at v_max if reached, brake to
    rest: its samples agree with the closed-form duration of a time-optimal move (the
    triangle or trapezoid of areas under the speed), end at the distance at rest, and keep
    within the limits."""
    v_max, a = 0.5, 10.0
    t, z = in_hole_move(distance, v0, v_max, a, 1e-5)
    peak = min(v_max, np.sqrt(a * distance + 0.5 * v0**2))
    expected = (peak - v0) / a + peak / a + max(0.0, distance - (peak**2 - v0**2) / (2 * a)
                                                - peak**2 / (2 * a)) / peak
    assert t[-1] == pytest.approx(expected, rel=1e-12)
    assert z[-1] == pytest.approx(distance, rel=1e-12)
    v = np.diff(z) / np.diff(t)
    assert v.max() <= v_max * (1 + 1e-12)
    assert (z[1] - z[0]) / (t[1] - t[0]) == pytest.approx(v0 + 0.5 * a * (t[1] - t[0]), rel=1e-9)


def test_largest_safe_constant_speed_is_the_edge_of_safety(model, robot):
    """Case b alone: at the speed found the safety rule finds it safe (on the exact
    simulation), and 5 % faster it does not."""
    task = load_task()
    case = build_cases(task)[1]
    insertion = InsertionTask.of(model, task, [case])
    s = largest_safe_speed(insertion)
    assert verdict(insertion, s).safe
    faster = constant_speed_strategy(insertion, 1.05 * s.contact_speed)
    assert not verdict(insertion, faster).safe
    # the approach runs at that speed too: from rest at a_max, then cruising
    v = s.contact_speed
    assert s.approach_s == pytest.approx(v / (2 * robot.a_max) + task.approach_height / v)
    # the insertion ends at the final depth, at rest
    assert s.z[-1] == pytest.approx(insertion.final_depth)
    last = np.diff(s.t)[-1]
    assert (s.z[-1] - s.z[-2]) / last <= robot.a_max * last * (1 + 1e-9)


def test_capping_the_min_curve_speed_until_safe(model, robot):
    """Case a alone: the min-curve overloads it under the compliant contact; with its speed
    capped at the value found the rule finds it safe, and a cap not far above is not (the
    peak is not monotone in the cap, so the next unsafe one is looked for in 5 % steps up to
    1.5×); the capped profile keeps below the min-curve and within the cap."""
    task = load_task()
    case = build_cases(task)[0]
    insertion = InsertionTask.of(model, task, [case])
    b = plan_baseline(model, [case])
    plain = stop_and_cross_strategy(insertion, b.min_curve)
    assert verdict(insertion, plain).peaks[0] > 1.0
    s, v_cap = largest_safe_cap(insertion, b.min_curve, b.H)
    assert verdict(insertion, s).safe
    through = s.t <= s.crossing_s
    assert np.max(np.diff(s.z[through]) / np.diff(s.t[through])) <= v_cap * (1 + 1e-6)
    assert np.all(s.z[through] <= b.min_curve.on(s.t[through]) + 1e-12)
    def safe_at(cap: float) -> bool:
        capped = speed_capped(b.min_curve, cap, robot.a_max, b.H)
        return verdict(insertion, stop_and_cross_strategy(insertion, capped)).safe

    assert not all(safe_at(v_cap * (1 + 0.05 * k)) for k in range(1, 11))
    assert s.approach_s == pytest.approx(plain.approach_s)   # the stop at contact is kept


def test_a_search_in_a_forked_process_is_the_search_here(model):
    """Case a alone: the cap's search on the fast simulator, run in a forked process beside
    this one, gives the cap of the same search run here to the bit, and the plan made from
    it is the plan of the whole search; a search that cannot succeed raises its error here."""
    task = load_task()
    case = build_cases(task)[0]
    insertion = InsertionTask.of(model, task, [case])
    b = plan_baseline(model, [case])
    stepper = ContactStepper(model, insertion.cases, insertion.law, insertion.limits)
    with Forked(cap_edge, insertion, b.min_curve, b.H, stepper) as there:
        here = cap_edge(insertion, b.min_curve, b.H, stepper)
        assert there.result() == here
    CASE_MEMO.clear()   # the whole search simulates its speeds again
    whole, v_whole = largest_safe_cap(insertion, b.min_curve, b.H, stepper=stepper)
    given, v_given = largest_safe_cap(insertion, b.min_curve, b.H, edge=here)
    assert v_given == v_whole
    assert np.array_equal(given.z, whole.z) and np.array_equal(given.t, whole.t)
    # from 0.2 m/s down by 1.5⁶ (17.6 mm/s) nothing is safe: the walk gives up, and says so
    with Forked(speed_edge, insertion, stepper, 0.2) as hopeless, \
            pytest.raises(InfeasibleError, match="at constant speed"):
        hopeless.result()


@pytest.mark.parametrize("speed, expected", [(0.5e-3, "safe"), (10e-3, "unsafe")])
def test_the_verdict_does_not_depend_on_how_long_one_looks(model, speed, expected):
    """Case b alone at a constant contact speed: simulated over the stated settle horizon and
    over 2× and 3× it, the rule gives the same verdict and the same numbers; and on a safe
    profile every simulated load after the insertion, however late, stays within the
    energy bound the verdict rests on."""
    from models.contact import simulate_contact

    task = load_task()
    insertion = InsertionTask.of(model, task, [build_cases(task)[1]])
    s = constant_speed_strategy(insertion, speed)
    rule = insertion.rule
    in_hole = insertion.crossing_time(s.t, s.z)
    verdicts = []
    for factor in (1.0, 2.0, 3.0):
        r = simulate_contact(model, insertion.cases, insertion.law, insertion.limits, s.t, s.z,
                             settle=factor * rule.horizon)
        assert r[0].t[-1] == pytest.approx(s.t[-1] + factor * rule.horizon)
        verdicts.append(rule.judge(r, in_hole))
        if expected == "safe":
            later = verdicts[-1].cases[0]
            assert later.later_peak_ratio <= later.bound.ratio <= 1.0
    assert [v.status for v in verdicts] == [expected] * 3
    for v in verdicts[1:]:
        assert v.cases[0].peak_ratio == verdicts[0].cases[0].peak_ratio
        assert v.cases[0].bound.ratio == verdicts[0].cases[0].bound.ratio


def test_the_verdict_holds_at_tenfold_tolerances_and_for_a_case_alone(model):
    """Cases a and d at 0.9 mm/s: the rule's verdict and its numbers (each case's peak and
    bound) are the same with the integrator's tolerance ten times tighter, and for case a
    simulated alone (safe; peaks 0.912 and 0.616, bounds 0.612 and 0.836); the spread is far
    inside the optimiser's 1 % margin."""
    from models.contact import CONTACT_RELTOL, simulate_contact

    task = load_task()
    cases = [c for c in build_cases(task) if c.name in ("a", "d")]
    insertion = InsertionTask.of(model, task, cases)
    s = constant_speed_strategy(insertion, 0.9e-3)
    rule, in_hole = insertion.rule, insertion.crossing_time(s.t, s.z)

    def judged(cases, reltol):
        r = simulate_contact(model, cases, insertion.law, insertion.limits, s.t, s.z,
                             settle=rule.horizon, reltol=reltol)
        v = rule.judge(r, in_hole)
        return v.status, np.array([[c.peak_ratio, c.bound.ratio] for c in v.cases])

    status, numbers = judged(insertion.cases, CONTACT_RELTOL)
    tight_status, tight = judged(insertion.cases, CONTACT_RELTOL / 10)
    alone_status, alone = judged(insertion.cases[:1], CONTACT_RELTOL)
    assert status == tight_status == alone_status == "safe"
    np.testing.assert_allclose(tight, numbers, rtol=1e-6)   # measured 1.3e-8
    np.testing.assert_allclose(alone, numbers[:1], rtol=1e-12)
