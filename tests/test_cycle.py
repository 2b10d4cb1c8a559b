"""The contact-consistent cycle problem (issue 5, in progress): the closed-form approach,
two single-case optima with closed-form answers solved by the same transcription, and the
safe strategies it is to be compared with."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from models.contact import ContactLaw, contact_loads, simulate_contact
from ocp.baseline import plan_baseline
from ocp.cases import build_cases
from ocp.cycle import CycleGuess, CycleOCP, CyclePlant, approach_time, robot_plants
from ocp.strategies import (
    constant_speed_strategy,
    largest_safe_cap,
    largest_safe_speed,
    speed_capped,
    stop_and_cross_strategy,
    strategy_peak,
)
from ocp.task import load_task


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


def guess_at_rest(N: int, h: float, H: float, n_plants: int, degree: int = 3) -> CycleGuess:
    t = np.arange(N + 1) * h
    z = H * (t / t[-1]) ** 2
    v = 2 * H * t / t[-1] ** 2
    return CycleGuess(h=h, v_c=0.0, z=z, v=v, u=np.diff(v) / h,
                      x=[np.zeros((N + 1, 6))] * n_plants,
                      x_inner=[np.zeros((N, degree - 1, 6))] * n_plants)


def test_unbinding_loads_give_the_double_integrator_optimum(model, robot):
    """With loads that never bind, the cycle is the z axis's own minimum time from rest over
    the approach height plus the chamfer depth: accelerate, cruise at v_max."""
    task = load_task()
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=1e7, damping=0.0, friction=0.0)
    plant = robot_plants(model, [case], law)[0]
    plant = CyclePlant(**{**plant.__dict__, "allowable": plant.allowable * 1e4})
    height, v_max, a = 0.025, robot.v_max, robot.a_max
    H = case.depth
    ocp = CycleOCP([plant], H, height, v_max, a, T_ref=H / v_max, N=20)
    sol = ocp.solve(guess_at_rest(20, H / v_max / 20, H, 1))
    assert sol.success, sol.status
    L = height + H
    exact = v_max / a + (L - v_max**2 / (2 * a)) / v_max
    assert sol.cycle_s == pytest.approx(exact, rel=1e-8)
    assert sol.v_c == pytest.approx(v_max, rel=1e-5)   # dT/dv_c vanishes at v_max


def test_one_mode_at_the_load_limit_matches_the_closed_form():
    """A one-mode hand m ẍ + k x = Fx on case a's face (tan α = 1), no z-axis limits, starting
    at rest at first contact: the fastest crossing presses with the allowable load F from
    t = 0+ (z leads tan α x by the penetration p* = F / (k_c tan α)), so x is the step
    response and the peg reaches h when tan α x + p* = h:
        T* = arccos(1 − k (d − p*/tan α) / F) / ω."""
    task = load_task()
    case = build_cases(task)[0]
    m, k_h, F, k_c = 2.0, 2e5, 25.0, 1e7
    law = ContactLaw(stiffness=k_c, damping=0.0, friction=0.0)
    x = ca.SX.sym("x", 6)
    xdot = ca.SX.sym("xdot", 6)
    w = ca.SX.sym("w", 3)
    # the mode is q = x[0]; the other five states are kept at rest by their own equations
    implicit = ca.Function("one_mode", [x, xdot, w],
                           [ca.vertcat(xdot[0] - x[3], xdot[1:3], m * xdot[3] + k_h * x[0] - w[0],
                                       xdot[4:6])])
    output = ca.Function("output", [x], [ca.vertcat(x[0], 0, 0, x[3], 0, 0)])
    d = case.misalignment[0]
    omega = np.sqrt(k_h / m)
    scale = np.r_[d, 1, 1, d * omega, 1, 1]
    plant = CyclePlant("one_mode", implicit, output, contact_loads(case, law),
                       np.array([F, np.inf, np.inf]), scale, np.r_[scale[3:], k_h * d, 1, 1])
    p_star = F / (k_c * case.tan_alpha)
    T_star = np.arccos(1 - k_h * (d - p_star / case.tan_alpha) / F) / omega
    N = 100
    ocp = CycleOCP([plant], case.depth, 0.0, np.inf, np.inf, T_ref=T_star, N=N, margin=0.0)
    sol = ocp.solve(guess_at_rest(N, T_star / N, case.depth, 1))
    assert sol.success, sol.status
    # z leaves z = 0 with ż = 0 as a parabola over the first interval, so the load switches on
    # one interval late: T_N = T* + T_N / (N + 1) (measured 1.019, 1.009, 1.005 intervals at
    # N = 50, 100, 200), the rest of the optimum is the closed form's
    assert sol.contact_s * N / (N + 1) == pytest.approx(T_star, rel=2e-4)
    assert sol.contact_s > T_star


def test_single_case_optimum_passes_the_forward_simulation(model, robot):
    """Case a alone, the task's contact, z-axis limits and approach: the optimum, driven
    through the exact (unsmoothed) contact and the nonlinear robot, keeps the load within
    the allowable one to 1 %."""
    task = load_task()
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=task.contact_stiffness, damping=task.contact_damping,
                     friction=task.mu)
    T_ref, N = 7.25e-3, 100
    ocp = CycleOCP(robot_plants(model, [case], law), case.depth, task.approach_height,
                   robot.v_max, robot.a_max, T_ref=T_ref, N=N)
    sol = ocp.solve(guess_at_rest(N, T_ref / N, case.depth, 1))
    assert sol.success, sol.status
    fine = np.linspace(0.0, sol.contact_s, 10 * N + 1)
    k = np.minimum((fine / sol.h).astype(int), N - 1)
    tau = fine - k * sol.h
    z = sol.z[k] + sol.v[k] * tau + sol.u[k] * tau**2 / 2
    r = simulate_contact(model, [case], law, fine, z)[0]
    assert r.peak_ratio <= 1.01
    # and it beats stopping at first contact: arriving with speed saves approach time
    assert sol.v_c > 0.0
    assert sol.approach_s < approach_time(0.0, task.approach_height, robot.v_max, robot.a_max)


def test_largest_safe_constant_speed_is_the_edge_of_safety(model, robot):
    """Case b alone: at the speed found its verified contact load is within the allowable,
    and 5 % faster it is not (the root is bracketed by independent simulations)."""
    task = load_task()
    case = build_cases(task)[1]
    law = ContactLaw(stiffness=task.contact_stiffness, damping=task.contact_damping,
                     friction=task.mu)
    s = largest_safe_speed(model, [case], law, case.depth, task.approach_height, robot.a_max)
    assert strategy_peak(model, [case], law, s)[0] <= 1.0
    faster = constant_speed_strategy(1.05 * s.contact_speed, case.depth, task.approach_height,
                                     robot.a_max, s.t[1])
    assert strategy_peak(model, [case], law, faster)[0] > 1.0
    # the approach runs at that speed too: from rest at a_max, then cruising
    v = s.contact_speed
    assert s.approach_s == pytest.approx(v / (2 * robot.a_max) + task.approach_height / v)


def test_capping_the_min_curve_speed_until_safe(model, robot):
    """Case a alone: the min-curve overloads it under the compliant contact; with its speed
    capped at the value found it does not, and capped 10 % higher it does (the peak is not
    monotone in the cap: the capped profile changes shape with it, and 2 % or 5 % higher can
    be safe again); the capped profile keeps below the min-curve and within the cap."""
    task = load_task()
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=task.contact_stiffness, damping=task.contact_damping,
                     friction=task.mu)
    b = plan_baseline(model, [case])
    plain = stop_and_cross_strategy(b.min_curve, task.approach_height, robot.v_max,
                                    robot.a_max)
    assert strategy_peak(model, [case], law, plain)[0] > 1.0
    s, v_cap = largest_safe_cap(model, [case], law, b.min_curve, b.H, task.approach_height,
                                robot.v_max, robot.a_max)
    assert strategy_peak(model, [case], law, s)[0] <= 1.0
    assert np.max(np.diff(s.z) / np.diff(s.t)) <= v_cap * (1 + 1e-6)
    assert np.all(s.z <= b.min_curve.on(s.t) + 1e-12)
    higher = speed_capped(b.min_curve, 1.1 * v_cap, robot.a_max, b.H)
    faster = stop_and_cross_strategy(higher, task.approach_height, robot.v_max, robot.a_max)
    assert strategy_peak(model, [case], law, faster)[0] > 1.0
    assert s.approach_s == pytest.approx(plain.approach_s)   # the stop at contact is kept
