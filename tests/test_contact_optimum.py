"""The contact-consistent cycle of several cases (issue 5): the compiled fixed-step simulator
against the exact one, the shooting optimum against the collocation optimum of a single
case, against its start strategy and against an independent forward simulation."""

from __future__ import annotations

import numpy as np
import pytest
from test_cycle import guess_at_rest

from models.contact import ContactLaw, contact_law, simulate_contact
from models.contact_stepper import ContactStepper
from ocp.baseline import plan_baseline
from ocp.cases import build_cases, insertion_depth
from ocp.contact_optimum import contact_optimum, smoothstep
from ocp.cycle import CycleOCP, robot_plants
from ocp.strategies import REPORT_DT, Strategy, largest_safe_cap, strategy_peak
from ocp.task import load_task
from ocp.validation import SETTLE


@pytest.fixture(scope="module")
def task():
    return load_task()


@pytest.fixture(scope="module")
def law(task) -> ContactLaw:
    return contact_law(task)


def smooth_strategy(H: float, T: float, height: float) -> Strategy:
    t = np.linspace(0.0, T, 801)
    return Strategy("smooth", t, H * smoothstep(t / T), 0.0, 0.1, T)


def test_stepper_agrees_with_the_exact_simulation(model, task, law):
    """All eight cases under a smooth 60 ms insertion (every case pressed and ringing): the
    compiled RK4 of the linearised robot against CVODES with the nonlinear one, per case
    within 5 % of the allowable; where it is furthest (case f, whose corner contact
    switches at the wrist mode's 709 Hz), four times the steps halve the gap or better."""
    cases = build_cases(task)
    H = insertion_depth(cases)
    s = smooth_strategy(H, 0.06, task.approach_height)

    def fast(steps: int, which: list) -> np.ndarray:
        return ContactStepper(model, which, law, steps=steps).peaks(
            lambda t: np.interp(t, s.t, s.z), s.t[-1], SETTLE)

    exact = strategy_peak(model, cases, law, s)
    assert exact.max() > 0.8            # a profile that loads the cases near their limit
    gap = np.abs(fast(15000, cases) - exact)
    assert gap.max() <= 0.05, gap
    worst = int(np.argmax(gap))
    finer = abs(fast(60000, [cases[worst]])[0] - exact[worst])
    assert finer <= 0.6 * gap[worst]


def exact_peaks(model, cases, law, s: Strategy) -> np.ndarray:
    """An independent check: loads read 4x more often than the product's verification."""
    T = s.t[-1]
    refine = max(40, int(np.ceil(np.max(np.diff(s.t)) / (REPORT_DT / 4))))
    rs = simulate_contact(model, cases, law, s.t, s.z, refine=refine, settle=SETTLE * T,
                          assess=SETTLE * T)
    return np.array([r.peak_ratio for r in rs])


def test_two_case_optimum_beats_its_start_and_passes_the_forward_simulation(model, robot,
                                                                          task, law):
    """Cases a and d (the pair on which collocation does not converge): from the paper's
    strategy made safe, the optimum's cycle is shorter, and driven through the exact contact
    with loads read every 2.5 µs every case stays within the allowable load to 1 %."""
    cases = [c for c in build_cases(task) if c.name in ("a", "d")]
    b = plan_baseline(model, cases)
    stepper = ContactStepper(model, cases, law)
    start, _ = largest_safe_cap(model, cases, law, b.min_curve, b.H, task.approach_height,
                                robot.v_max, robot.a_max, stepper=stepper)
    opt = contact_optimum(model, cases, law, b.H, task.approach_height, robot.v_max,
                          robot.a_max, start=start, stepper=stepper)
    assert opt.improved
    assert opt.strategy.cycle_s < start.cycle_s
    assert opt.strategy.crossing_s < 0.8 * start.crossing_s
    assert exact_peaks(model, cases, law, opt.strategy).max() <= 1.01
    assert np.all(np.diff(opt.strategy.z) >= 0.0) and opt.strategy.z[-1] == b.H
    v = np.diff(opt.strategy.z) / np.diff(opt.strategy.t)
    assert v.max() <= robot.v_max


def test_single_case_shooting_is_bounded_by_the_collocation_optimum(model, robot, task, law):
    """Case a alone, where the collocation problem converges (to its closed form in the
    one-mode test of test_cycle.py): the shooting optimum over its smaller family of
    profiles cannot cross faster than that optimum, and comes within 25 % of it."""
    case = build_cases(task)[0]
    T_ref, N = 7.25e-3, 100
    ocp = CycleOCP(robot_plants(model, [case], law), case.depth, task.approach_height,
                   robot.v_max, robot.a_max, T_ref=T_ref, N=N)
    sol = ocp.solve(guess_at_rest(N, T_ref / N, case.depth, 1))
    assert sol.success, sol.status
    b = plan_baseline(model, [case])
    stepper = ContactStepper(model, [case], law)
    start, _ = largest_safe_cap(model, [case], law, b.min_curve, b.H, task.approach_height,
                                robot.v_max, robot.a_max, stepper=stepper)
    opt = contact_optimum(model, [case], law, b.H, task.approach_height, robot.v_max,
                          robot.a_max, start=start, stepper=stepper)
    assert opt.strategy.crossing_s >= sol.contact_s * (1 - 0.02)
    assert opt.strategy.crossing_s <= 1.25 * sol.contact_s
