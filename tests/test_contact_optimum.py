"""The contact-consistent optimum: the compiled stepper and its derivatives against the exact
simulation and finite differences, the NLP against a closed form, its answer from several
starts, and every answer verified by the safety rule on the exact simulation."""

from __future__ import annotations

import functools
import itertools
import types

import numpy as np
import pytest

from models.contact_stepper import (
    ContactStepper,
    arm_parameters,
    limit_parameters,
    shooting,
    shooting_values,
)
from ocp.contact_plan.contact_ocp import ContactOCP
from ocp.contact_plan.contact_optimum import contact_optimum, smoothstep
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import rest_to_rest_time
from ocp.contact_plan.strategies import Strategy, largest_safe_cap, strategy
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline


@pytest.fixture(scope="module")
def task():
    return load_task()


def smooth_strategy(insertion: InsertionTask, T: float) -> Strategy:
    t = np.linspace(0.0, T, 801)
    return strategy(insertion, "smooth", t, insertion.chamfer_end * smoothstep(t / T), 0.0, 0.1)


def stepper_for(insertion: InsertionTask, **options) -> ContactStepper:
    return ContactStepper(insertion.model, insertion.cases, insertion.law, insertion.limits,
                          **options)


def test_stepper_agrees_with_the_exact_simulation(model, task):
    """All eight cases under a smooth 30 ms insertion (every case pressed): the compiled
    RK4 of the linearised robot against CVODES with the nonlinear one, until every case is
    in the hole (what the safety rule simulates), per case within a tenth of the optimiser's
    margin; and the energies in the hole, on which the rest of the rule rests, to 1e-3."""
    from ocp.contact_plan.contact_ocp import MARGIN

    insertion = InsertionTask.of(model, task, build_cases(task))
    s = smooth_strategy(insertion, 0.03)
    verdict = insertion.verdict(s.t, s.z)
    exact = np.array([c.peak_ratio for c in verdict.cases])
    assert exact.max() > 0.8            # a profile that loads the cases near their limit
    fast, energies = stepper_for(insertion).peaks(lambda t: np.interp(t, s.t, s.z),
                                                  s.crossing_s)
    assert np.abs(fast - exact).max() <= 0.1 * MARGIN
    exact_energy = np.array([c.bound.energy for c in verdict.cases])
    np.testing.assert_allclose(energies, exact_energy, rtol=1e-3, atol=1e-9)


def test_shooting_derivatives_match_finite_differences(model, task):
    """The sensitivities that ride along with the states (cases a and h, smoothed law):
    every load row's and energy's derivative by each coefficient and by T against central
    differences, to 1e-5 of the largest."""
    from models.contact import law_parameters

    cases = [c for c in build_cases(task) if c.name in "ah"]
    insertion = InsertionTask.of(model, task, cases)
    K, steps, every = 6, 400, 2
    f = shooting(len(cases), steps, K, every)
    P = np.column_stack([law_parameters(c, insertion.law, 0.0, 2e-8) for c in cases])
    args = [insertion.chamfer_end, P, arm_parameters(model, cases),
            limit_parameters(insertion.limits)]
    c, T = np.linspace(0.0, 1.0, K) ** 1.3, 0.02
    rows, rows_x, energy, energy_x = (a.full() for a in f(c, T, *args))
    J = rows_x.reshape(6, K + 1, len(cases), -1, order="F")
    for j in range(K + 1):
        h = 1e-6 if j < K else 1e-6 * T
        up = c + (np.arange(K) == j) * h, T + (j == K) * h
        down = c - (np.arange(K) == j) * h, T - (j == K) * h
        r1, _, e1, _ = (a.full() for a in f(*up, *args))
        r0, _, e0, _ = (a.full() for a in f(*down, *args))
        fd = ((r1 - r0) / (2 * h)).reshape(6, len(cases), -1, order="F")
        assert np.abs(J[:, j] - fd).max() <= 1e-5 * np.abs(fd).max() + 1e-9
        np.testing.assert_allclose(energy_x[j], ((e1 - e0) / (2 * h)).ravel(), rtol=1e-5,
                                   atol=1e-12)


def test_trial_points_values_are_the_shooting_functions_bits(model, task):
    """The run without the sensitivities (what a line search's trial point costs) gives the
    very rows and energies of the run with them, to the bit: the solver's path does not
    depend on which of the two answered."""
    from models.contact import law_parameters

    cases = [c for c in build_cases(task) if c.name in "adh"]
    insertion = InsertionTask.of(model, task, cases)
    K, steps, every = 4, 300, 1
    P = np.column_stack([law_parameters(c, insertion.law, 0.0, 2e-8) for c in cases])
    args = [insertion.chamfer_end, P, arm_parameters(model, cases),
            limit_parameters(insertion.limits)]
    full, values = shooting(len(cases), steps, K, every), shooting_values(len(cases), steps, K,
                                                                          every)
    for c, T in ((np.array([0.0, 0.3, 0.7, 1.0]), 0.02), (np.array([0.0, 0.05, 0.9, 1.0]), 0.011)):
        rows, _, energy, _ = (a.full() for a in full(c, T, *args))
        rows_alone, energy_alone = (a.full() for a in values(c, T, *args))
        assert rows.max() > 0.5                 # the cases pressed
        assert np.array_equal(rows, rows_alone)
        assert np.array_equal(energy.ravel(), energy_alone.ravel())


def test_the_cases_shooting_split_over_threads_gives_the_bits_of_one_call(model, task):
    """The cases in groups, each group's compiled call in its own thread (the last group
    padded to the others' size), give the rows, the energies and their Jacobian of one call
    of every case, to the bit: the solver's path does not depend on how many threads share
    the cases, nor on the padding."""
    from ocp.contact_plan.contact_ocp import Shooting

    cases = [c for c in build_cases(task) if c.name in "adh"]
    insertion = InsertionTask.of(model, task, cases)
    one, split = (Shooting(insertion, 4, 300, 1, 2e-8, 0.01, threads=n) for n in (1, 2))
    # two groups of two columns, the second padded with a copy of its one case
    assert [(p[2].shape[1], p[4]) for p in split.parts] == [(2, 2), (2, 1)]
    for x in (np.array([0.3, 0.7, 2.0]), np.array([0.05, 0.9, 1.1])):
        value, J = one.evaluate(x)
        assert value[:one.n_rows].max() > 0.5          # the cases pressed
        np.testing.assert_array_equal(split.value(x), value)
        split_value, split_J = split.evaluate(x)
        np.testing.assert_array_equal(split_value, value)
        np.testing.assert_array_equal(split_J, J)


def test_unbinding_loads_give_the_z_axis_own_fastest_move(model, robot):
    """Limits no load reaches: the NLP's cycle is the z axis's own fastest move from rest at
    the start height to rest at the final depth (accelerate, cruise, brake: closed form),
    through the approach's, the chamfer phase's and the in-hole move's formulas at once."""
    task = load_task(**{"loads.normal_max_N": 1e6, "loads.tau_z_Nm": 1e6},
                     cases={"a": {"dx": 1, "dy": 0, "dtheta": 0}})
    insertion = InsertionTask.of(model, task, build_cases(task))
    ocp = ContactOCP(insertion, T_max=2e-3, coefficients=4)
    t = np.linspace(0.0, 1e-3, 51)
    solution = ocp.solve(ocp.fit(t, insertion.chamfer_end * t / t[-1], 1e-3), "a line")
    assert solution.success, solution.status
    exact = rest_to_rest_time(task.approach_height + insertion.final_depth, robot.v_max,
                              robot.a_max)
    assert solution.cycle_s == pytest.approx(exact, rel=1e-6)


class OneModeHand:
    """A hand with one loaded mode, x: m ẍ + c ẋ + k x = Fx (J0 = I; y and θz are never
    loaded by a case misaligned in x alone). Heavily damped, so that its load follows the
    speed without ringing: the shape of robot the stepper and the NLP take (M0, C, K, J0)."""

    def __init__(self, m: float, c: float, k: float):
        self.M0, self.C, self.K = np.diag([m, m, 1e-4]), np.diag([c, c, 1.0]), np.diag([k, k, 10.0])
        self.J0 = np.eye(3)
        self.robot = types.SimpleNamespace(gripper_compliance=0.0)

    def natural_frequencies(self) -> np.ndarray:
        return np.sqrt(np.diag(self.K) / np.diag(self.M0))


def test_one_mode_hand_at_its_load_limit_meets_the_closed_form():
    """One case (dx only, 45°, no friction), one overdamped mode: on the chamfer the peg
    slides sideways at δ̇ = ż / tan α, so (stiff contact, light mass) the face's normal force
    is N = (c ż + k z) / (tan²α cos α), and N ≤ N* = (1 − margin) N_max is ż ≤ a − b z with
    a = N* tan²α cos α / c, b = k / c. The fastest crossing rides that bound:
    z(t) = (a / b)(1 − e^(−b t)), T* = −ln(1 − b h_c / a) / b, met at ż = a and left at
    a − b h_c; the cycle adds the rigid approach to that speed and the in-hole move from it
    (accelerate, brake: closed form). No profile crosses before (h_c − p_max) / a, p_max =
    N* cos α / k_c the contact's largest penetration. From two starts IPOPT meets T*, the
    speeds and the cycle to 1e-4 and rides the load bound, with either solver."""
    from models.contact import ContactLaw, LoadLimits
    from ocp.contact_plan.contact_ocp import MARGIN

    m, c, k, k_c = 0.07, 6187.0, 1e3, 1e8          # kg, N s/m, N/m, N/m
    height = depth = 5e-4                          # m: the approach and the in-hole move
    v_max, a_max = 0.1, 10.0
    task = load_task(cases={"a": {"dx": 1, "dy": 0, "dtheta": 0}})
    case = build_cases(task)[0]
    insertion = InsertionTask(OneModeHand(m, c, k), [case], ContactLaw(k_c, 0.0, 0.0),
                              LoadLimits("contact", 25.0, 25.0, 0.5, task.normal_max),
                              height, depth, v_max, a_max)
    h = insertion.chamfer_end
    tan_a = case.tan_alpha
    cos_a = 1.0 / np.sqrt(1.0 + tan_a**2)
    N_star = (1.0 - MARGIN) * task.normal_max
    a, b = N_star * tan_a**2 * cos_a / c, k / c
    T_star = -np.log(1.0 - b * h / a) / b
    v_end = a - b * h
    T_floor = (h - N_star * cos_a / k_c) / a

    def from_rest(v: float, distance: float) -> float:
        """Rest to speed v over `distance` (or v to rest): accelerate, brake (no cruise)."""
        peak = np.sqrt(a_max * distance + 0.5 * v**2)
        assert peak < v_max
        return (2.0 * peak - v) / a_max

    cycle = from_rest(a, height) + T_star + from_rest(v_end, depth)
    # the RK4 steps stay stable on the fast root of m s² + c s + k_c up to T = 2 T*
    T0 = 1.5 * T_star
    t = np.linspace(0.0, T0, 51)
    for solver, name in itertools.product(("sqpmethod", "ipopt"), ("a line", "a smoothstep")):
        ocp = ContactOCP(insertion, T_max=2.0 * T_star, coefficients=4, solver=solver)
        z0 = h * (t / T0 if name == "a line" else smoothstep(t / T0))
        solution = ocp.solve(ocp.fit(t, z0, T0), name)
        name = f"{solver} from {name}"
        assert solution.success, (name, solution.status)
        T = ocp.shape(solution.x)[1]
        v_c, v_T = (float(v) for v in ocp.speeds(solution.x))
        assert T >= T_floor
        assert T == pytest.approx(T_star, rel=1e-4), name
        assert v_c == pytest.approx(a, rel=1e-4) and v_T == pytest.approx(v_end, rel=1e-3), name
        assert solution.cycle_s == pytest.approx(cycle, rel=1e-4), name
        assert ocp.rows(solution.x).max() == pytest.approx(1.0 - MARGIN, abs=1e-5), name


CONFIGURATIONS = {
    "45 deg, paper's hole": ({}, {}),
    "30 deg, paper's hole": ({"chamfer_deg": 30.0}, {}),
    # where the rigid optimiser beats the min-curve by 15 % (MODEL.md §17)
    "45 deg, hole (-0.082, 0.490) m": ({}, {"hole.x_m": -0.082, "hole.y_m": 0.490}),
}


# With IPOPT (limited-memory Hessian) the starts reached local optima up to 2.5 % apart and
# a 1e-9 change of the inputs moved the answer by 2.4 %; the active-set SQP reaches one answer
# from every start at all three configurations (MODEL.md §18).
PERTURBED_AT = "45 deg, paper's hole"
MOVED_HOLE = "45 deg, hole (-0.082, 0.490) m"
REFERENCE_AT = "30 deg, paper's hole"   # the per-case references at one configuration (CI time)


@functools.cache
def optimum_at(config: str, scale: float = 1.0) -> tuple:
    """Cases a and d at one configuration, the misalignment and the stiffness of joint 1
    scaled by `scale`: the insertion, its heuristic strategies and the contact optimum from
    the paper's strategy made safe, the largest safe constant speed and two smooth shapes."""
    from models.scara import ScaraModel
    from ocp.contact_plan.strategies import largest_safe_speed
    from ocp.sweep import point_inputs

    task_changes, hole = CONFIGURATIONS[config]
    changes = {**task_changes, **hole}
    if scale != 1.0:
        changes.update({"misalignment.d_m": 5e-5 * scale, "robot.k1": 36722.0 * scale})
    task, robot = point_inputs(changes, None, None)
    model = ScaraModel(robot)
    cases = [c for c in build_cases(task) if c.name in ("a", "d")]
    insertion = InsertionTask.of(model, task, cases)
    b = plan_baseline(model, cases)
    stepper = stepper_for(insertion)
    paper, _ = largest_safe_cap(insertion, b.min_curve, b.H, stepper=stepper)
    constant = largest_safe_speed(insertion, stepper=stepper)
    opt = contact_optimum(insertion, paper, [constant],
                          reference=scale == 1.0 and config == REFERENCE_AT)
    return robot, insertion, paper, constant, opt


GAP = 0.02   # the optimiser's in-loop simulation against the exact one, per case: measured up
             # to 1.46e-2 of the allowable (case d at the moved hole, where it does not bind;
             # 5.8e-3 where it binds), bounded here at about 1.4 times that


def second_judgement(insertion: InsertionTask, s) -> object:
    """The rule's verdict on s from a fresh task whose exact simulation is BDF at 1e-11 (the
    product's is Adams at 1e-9): nothing simulated before is reused."""
    fresh = InsertionTask(insertion.model, insertion.cases, insertion.law, insertion.limits,
                          insertion.height, insertion.insertion_depth, insertion.v_max,
                          insertion.a_max, insertion.workers, reltol=1e-11, method="bdf")
    return fresh.verdict(s.t, s.z)


@pytest.mark.parametrize("config", list(CONFIGURATIONS))
def test_optimum_is_verified_and_beats_the_heuristics(config):
    """Cases a and d at two chamfers and where the rigid optimiser beats the paper: the answer
    is safe by a second judgement (BDF at 1e-11 on a fresh task, every case within 1e-4 of
    the rule's numbers), faster than both heuristics, within the z axis's limits, and (where
    the references are solved) no faster than any case alone: each case-alone solve's own
    answer, not bounded by the plan, is no slower than the plan (the plan is feasible for each
    case alone). The rows go to CI's comparison table."""
    from conftest import CONTACT_COMPARISON

    robot, insertion, paper, constant, opt = optimum_at(config)
    assert len(opt.runs) == 4 and any(r.safe for r in opt.runs)
    best = opt.strategy.cycle_s
    again = second_judgement(insertion, opt.strategy)
    assert again.safe
    np.testing.assert_allclose(again.peaks, opt.verdict.peaks, rtol=1e-4)
    assert best < min(paper.cycle_s, constant.cycle_s)
    z, t = opt.strategy.z, opt.strategy.t
    assert np.all(np.diff(z) >= 0.0) and z[-1] == pytest.approx(insertion.final_depth)
    assert (np.diff(z) / np.diff(t)).max() <= robot.v_max * (1 + 1e-9)
    alone = opt.reference.get("slowest_cycle_s", np.nan)
    if config == REFERENCE_AT:
        own = {r["case"]: r["own_cycle_s"] for r in opt.reference["cases"]}
        assert all(T <= best * (1 + 1e-6) for T in own.values()), own
        assert alone == max(own.values())
    CONTACT_COMPARISON.append({
        "config": config, "constant": constant.cycle_s, "paper": paper.cycle_s,
        "optimum": best, "saving": 1 - best / paper.cycle_s,
        "worst": float(opt.verdict.peaks.max()), "spread": opt.spread,
        "alone": alone,
        "verdicts": "/".join(r.verdict.status if r.verdict else "failed" for r in opt.runs)})


@pytest.mark.parametrize("config", list(CONFIGURATIONS))
def test_the_optimisers_simulation_is_within_its_gap_of_the_exact_one(config):
    """Every start's answer: per case, the rule's ratio on the exact simulation (nonlinear
    robot, unsmoothed law, CVODES) lies within GAP of what the optimiser's own simulation
    (linearised, smoothed, RK4) saw at that answer, and the margin it was planned within is
    the default or the measured gap's (widened only when the gap asked for it)."""
    from ocp.contact_plan.contact_ocp import MARGIN
    from ocp.contact_plan.contact_optimum import GAP_PAD

    opt = optimum_at(config)[-1]
    for r in opt.runs:
        if r.strategy is None:
            continue
        gaps = np.array(list(r.report["gap_to_exact"].values()))
        assert np.abs(gaps).max() <= GAP, (r.start, r.report["gap_to_exact"])
        margin = r.report["margin"]
        assert margin == MARGIN or margin >= gaps.max() + GAP_PAD - 1e-12, r.start


@pytest.mark.parametrize("config", list(CONFIGURATIONS))
def test_the_starts_that_give_no_verified_answer_are_few_and_named(config):
    """Most starts end in an answer the rule verifies (three of four at least: with IPOPT,
    and with DAQP's QPs, one or two starts at the moved hole gave none, and which one moved
    with the thread count); every start that does not says why (its status, or its verdict
    and its reason), so that a failure is read, not hidden."""
    opt = optimum_at(config)[-1]
    verified = [r for r in opt.runs if r.safe]
    assert len(verified) >= 3, [(r.start, r.report["status"]) for r in opt.runs]
    for r in opt.runs:
        if not r.safe:
            assert r.report["status"] and (r.verdict is None or r.verdict.reason), r.start


@pytest.mark.parametrize("config", list(CONFIGURATIONS))
def test_every_start_reaches_the_same_answer(config):
    """From each of the four starts the verified answer lies within 1 % of the best."""
    opt = optimum_at(config)[-1]
    best = opt.strategy.cycle_s
    assert all(r.strategy.cycle_s <= best * 1.01 for r in opt.runs if r.safe)
    assert opt.spread <= 0.01


@pytest.mark.parametrize("config", [PERTURBED_AT, MOVED_HOLE])
def test_a_start_refined_with_another_reaches_what_it_would_alone(config):
    """Starts whose coarse answers coincide are refined once: each start refined with
    another's coarse answer, refined from its own instead, reaches the same cycle (to 1e-9)
    and the same plan (to 1e-9 of the depth). At 45° three starts share one coarse optimum;
    at the moved hole the starts reach distinct ones, which must not be merged."""
    from ocp.contact_plan.contact_optimum import STAGES, first_stage, last_stages, starts_for

    _, insertion, paper, constant, opt = optimum_at(config)
    shared = [r for r in opt.runs if r.report["refined_with"] != r.start]
    if config == PERTURBED_AT:
        assert shared, "no two starts reached the same coarse optimum here"
    longest = max(paper.crossing_s, constant.crossing_s)
    ocps = [ContactOCP(insertion, T_max=2.0 * longest, coefficients=K) for K in STAGES]
    starts = dict(starts_for(ocps[0], paper, [constant]))
    for r in shared:
        _, alone = last_stages(ocps, first_stage(ocps, r.start, starts[r.start]))
        assert alone.cycle_s == pytest.approx(r.strategy.cycle_s, rel=1e-9), r.start
        z = np.interp(r.strategy.t, alone.t, alone.z)
        assert np.abs(z - r.strategy.z).max() <= 1e-9 * insertion.final_depth, r.start


def test_the_answer_does_not_move_with_its_inputs_by_1e_9():
    """Cases a and d: the misalignment and the stiffness of joint 1 changed by 1e-9 relative
    move the contact optimum's cycle by less than 0.1 % (the whole procedure: the searches for
    the heuristic starts, every start's solve, the verification)."""
    nominal = optimum_at(PERTURBED_AT)[-1].strategy.cycle_s
    moved = optimum_at(PERTURBED_AT, 1.0 + 1e-9)[-1].strategy.cycle_s
    assert abs(moved / nominal - 1.0) < 1e-3


def test_stepper_keeps_its_step_on_long_profiles(model, task):
    """A slow, 400 ms insertion (cases a and f): the stepper runs its compiled loop several
    times to keep the step at most DT_MAX and agrees with CVODES as on a short one."""
    from models.contact_stepper import DT_MAX, STEPS
    from ocp.contact_plan.contact_ocp import MARGIN

    cases = [c for c in build_cases(task) if c.name in ("a", "f")]
    insertion = InsertionTask.of(model, task, cases)
    s = smooth_strategy(insertion, 0.4)
    assert s.crossing_s / STEPS > DT_MAX            # one run would step too coarsely
    fast, energies = stepper_for(insertion).peaks(lambda t: np.interp(t, s.t, s.z),
                                                  s.crossing_s)
    verdict = insertion.verdict(s.t, s.z)
    exact = np.array([c.peak_ratio for c in verdict.cases])
    # the same bound as on a short profile: a tenth of the margin the optimiser plans within
    assert np.abs(fast - exact).max() <= 0.1 * MARGIN
    np.testing.assert_allclose(energies, [c.bound.energy for c in verdict.cases], rtol=1e-3,
                               atol=1e-9)
