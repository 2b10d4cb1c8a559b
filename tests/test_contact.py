"""The compliant contact of the whole hole: convergence to the rigid compatibility, the face
force's direction, both sides, the walls and the clearance, the energy balance that the
safety rule's bound rests on, and the bound against an independent search."""

from __future__ import annotations

import numpy as np
import pytest

from models.contact import EDGE_RADIUS, SIDES, V_SLIP, ContactLaw, contact_loads, simulate_contact
from models.errors import InputError
from models.simulation import step_response
from models.wall_bound import WallBoundProblem, bounds
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.strategies import constant_speed_strategy, stop_and_cross_strategy
from ocp.problem.cases import build_cases
from ocp.problem.task import contact_law, load_limits, load_task
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.profiles import constant_speed


@pytest.fixture(scope="module")
def case_a_plan(model):
    """Case a alone (dx only) and its own min-curve, built from its step response."""
    task = load_task()
    case = build_cases(task)[0]
    return task, case, plan_baseline(model, [case]).reference


def test_deflection_converges_to_the_rigid_solution_like_one_over_k(model, case_a_plan):
    """Case a on its own min-curve, on the chamfer (z ≤ h_c): the rigid contact holds
    z = g_a(Δ), which the step response under the full allowable load does by construction,
    so that step response is the rigid solution. With both sides, the walls and the
    clearance present, the compliant Δx must still approach it, and the pressed face's
    penetration vanish, like 1/k_c."""
    task, case, profile = case_a_plan
    err, pen = {}, {}
    for k in (1e7, 1e8):
        r = simulate_contact(model, [case], contact_law(task, k), load_limits(task),
                             profile.t, profile.z, report_dt=1e-6)[0]
        rigid = step_response(model, case.load_step, r.t)
        dx_rigid = rigid.x[:, :3] @ model.J0[0]
        on_chamfer = r.z <= case.chamfer_end - EDGE_RADIUS
        err[k] = np.abs(r.deflection[:, 0] - dx_rigid)[on_chamfer].max()
        pen[k] = r.penetration[on_chamfer, SIDES.index("x+")].max()
    assert err[1e8] < 0.02 * case.misalignment[0]          # within 1 µm of the rigid motion
    assert err[1e8] / err[1e7] == pytest.approx(0.1, rel=0.1)
    assert pen[1e8] / pen[1e7] == pytest.approx(0.1, rel=0.1)


def test_the_exact_simulation_agrees_with_a_second_method(model, monkeypatch):
    """Case a under the paper's strategy (stop, min-curve, the in-hole move to the depth),
    over the insertion and the settle horizon, where the hand rings between the walls: the
    exact simulation (CVODES, Adams-Moulton at reltol 1e-9) against CVODES's other multistep
    method (BDF) a hundred times tighter. Every side's peak normal force agrees to 2e-5 of
    the largest (measured 5.4e-6; BDF at 1e-9 itself 8.9e-6, Adams at 1e-8 4.6e-5)."""
    import models.contact as contact

    task = load_task()
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    s = stop_and_cross_strategy(insertion, plan_baseline(model, cases).min_curve)

    def peaks(reltol: float) -> np.ndarray:
        r = simulate_contact(model, cases[:1], contact_law(task), load_limits(task), s.t, s.z,
                             settle=insertion.rule.horizon, reltol=reltol)[0]
        return np.abs(r.normal).max(axis=0)

    adams = peaks(contact.CONTACT_RELTOL)
    monkeypatch.setattr(contact, "CONTACT_METHOD", "bdf")
    bdf = peaks(contact.CONTACT_RELTOL / 100)
    assert np.abs(adams - bdf).max() < 2e-5 * bdf.max()


def test_the_later_loads_read_coarser_are_the_same_simulation(model):
    """The rule's full simulation reads the loads every 2 µs until every case is in the hole
    and every 10 µs after (where the energy bound decides): against reading every 2 µs
    throughout (case a, the paper's strategy, the settle horizon), the same states at the
    same times until then, so the same verdict, and every later peak within 1e-3 of the
    finer read's (a sinusoid of the 709 Hz mode read 140 times a period: within 2.5e-4; the
    ringing between the walls is chaotic, so the two runs part at 1e-8 after that)."""
    from ocp.contact_plan.insertion import LATER_REPORT_DT, REPORT_DT

    task = load_task()
    cases = build_cases(task)[:1]
    insertion = InsertionTask.of(model, task, cases)
    s = stop_and_cross_strategy(insertion, plan_baseline(model, cases).min_curve)
    coarse = insertion.responses(s.t, s.z)[0]
    fine = simulate_contact(model, cases, insertion.law, insertion.limits, s.t, s.z,
                            settle=insertion.rule.horizon, report_dt=REPORT_DT)[0]
    in_hole = insertion.crossing_time(s.t, s.z)
    k = int(np.searchsorted(coarse.t, in_hole + 10 * REPORT_DT))
    assert np.diff(coarse.t[k:]).max() == pytest.approx(LATER_REPORT_DT)
    np.testing.assert_array_equal(coarse.t[:k], fine.t[:k])
    np.testing.assert_allclose(coarse.x[:k], fine.x[:k], rtol=0,
                               atol=1e-12 * np.abs(fine.x).max())
    assert insertion.rule.judge([fine], in_hole).peaks == pytest.approx(
        insertion.verdict(s.t, s.z).peaks, rel=1e-9)
    later = fine.t > in_hole
    for name in ("normal", "w"):
        a = np.abs(getattr(coarse, name)[coarse.t > in_hole]).max(axis=0)
        b = np.abs(getattr(fine, name)[later]).max(axis=0)
        np.testing.assert_allclose(a, b, rtol=1e-3, err_msg=name)


@pytest.mark.parametrize("mu", [0.0, 0.2])
def test_face_force_is_normal_to_the_face_without_friction(model, mu):
    """At 30°, case a, on its x+ face: the force the face puts on the peg, (lateral,
    vertical), makes the angle atan μ with the face normal (sin α, cos α) while the peg
    slides into the hole: exactly normal without friction. And the hand feels the lateral
    force (action = reaction)."""
    task = load_task(chamfer_deg=30.0, **{"loads.mu": mu})
    case = build_cases(task)[0]
    profile = plan_baseline(model, [case]).reference
    r = simulate_contact(model, [case], contact_law(task), load_limits(task), profile.t,
                         profile.z)[0]
    on = ((r.vertical[:, 0] > 1.0) & (r.z < case.chamfer_end - EDGE_RADIUS)
          & (r.normal[:, 1:].max(axis=1) == 0.0))          # the x+ face alone
    assert on.sum() > 100
    lateral, vertical = r.lateral[on, 0], r.vertical[on, 0]
    alpha = np.radians(30.0)
    angle_from_normal = alpha - np.arctan2(lateral, vertical)
    # the peg slides down the face at Δ̇x cos α + ż sin α ≥ Δ̇x cos α: beyond 20 V_SLIP the
    # smoothed sign of the friction is 1 to 1e-17
    sliding = (r.x[on, 3:] @ model.J0[0]) * np.cos(alpha) > 20 * V_SLIP
    assert sliding.sum() > 50
    np.testing.assert_allclose(angle_from_normal[sliding], np.arctan(mu), atol=1e-9)
    np.testing.assert_allclose(r.w[on, 0], lateral, rtol=1e-12)
    np.testing.assert_allclose(r.reaction[on], vertical, rtol=1e-12)   # one face only
    np.testing.assert_allclose(r.normal[on, 0][sliding],
                               (lateral * np.sin(alpha) + vertical * np.cos(alpha))[sliding],
                               rtol=1e-9)


def test_a_hand_past_alignment_meets_the_opposite_wall():
    """Case a in the hole, its hand held at Δx: pushed beyond alignment by more than the
    clearance it meets the wall on the far side (the lateral load changes sign), within the
    clearance nothing touches, short of it the near wall pushes. Both corners of the side
    touch (ψ = 0), so the wall's force is k_c tan² α per metre of overhang."""
    task = load_task()
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=1e7, damping=0.0, friction=0.0)
    d, c, tan_a = case.misalignment[0], case.clearance, case.tan_alpha
    loads = contact_loads(case, law)
    deep = [case.chamfer_end + 1e-3, 0.0]
    for dx, side, sign in ((d - c - 2e-6, 0, 1.0), (d + c + 2e-6, 1, -1.0)):
        out = np.array(loads([dx, 0.0, 0.0], np.zeros(3), deep)).ravel()
        assert np.sign(out[0]) == sign
        assert out[4 + side] == pytest.approx(law.stiffness * tan_a**2 * 2e-6, rel=1e-9)
        assert out[0] == pytest.approx(sign * out[4 + side], rel=1e-12)
    for dx in np.linspace(d - c + 1e-9, d + c - 1e-9, 7):
        out = np.array(loads([dx, 0.0, 0.0], np.zeros(3), deep)).ravel()
        assert np.all(out[:8] == 0.0)


def test_the_moment_passes_through_alignment_smoothly():
    """Both corners of a side pressed: the moment is linear in the residual rotation through
    ψ = 0 (it switched sign there with a single leading corner), with the rotational
    stiffness of two corners at ± b/2: k/2 tan² α (b/2)² · 2."""
    task = load_task()
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=1e7, damping=0.0, friction=0.0)
    loads = contact_loads(case, law)
    d, c, b, tan_a = case.misalignment[0], case.clearance, case.peg_width, case.tan_alpha
    deep = [case.chamfer_end + 1e-3, 0.0]
    dx = d - c - 3e-6                       # 3 µm into the x+ wall
    small = np.array([-2e-5, -1e-5, 0.0, 1e-5, 2e-5])   # |ψ| (b/2) < 3 µm: both corners in
    tau = np.array([float(loads([dx, 0.0, th], np.zeros(3), deep)[2]) for th in small])
    k_rot = law.stiffness / 2 * tan_a**2 * (b / 2) ** 2 * 2
    np.testing.assert_allclose(tau, -k_rot * small * case.signs[2], rtol=2e-3, atol=1e-12)


def test_overshoot_past_alignment_is_bounded_by_clearance_and_penetration(model, case_a_plan):
    """The paper's min-curve drives case a into the hole unaligned: the hand rings between
    the walls. In the hole it meets the far wall, and its travel past alignment never
    exceeds the clearance plus the walls' deepest penetration, a few µm (it was 191 µm with
    the far side missing)."""
    task, case, profile = case_a_plan
    insertion = InsertionTask.of(model, task, [case])
    t, z = insertion.finish(profile.t, profile.z)
    r = insertion.responses(t, z)[0]
    assert r.far_side_peak["x-"] > 1.0
    far = r.overhang[r.z >= case.chamfer_end, SIDES.index("x-")]
    assert r.overshoot(in_hole=True)["x"] <= case.clearance + max(far.max(), 0.0) + 1e-12
    assert r.overshoot(in_hole=True)["x"] <= case.clearance + r.wall_penetration + 1e-12
    assert case.clearance < r.overshoot(in_hole=True)["x"]
    assert r.wall_penetration < 30e-6


def test_a_peg_within_the_clearance_slides_in_without_lateral_load(model):
    """A misalignment smaller than the clearance: the peg never touches the chamfer or the
    walls, all the way to the insertion depth and over the horizon."""
    task = load_task(**{"misalignment.d_m": 4e-6},
                     cases={"a": {"dx": 1, "dy": 0, "dtheta": 0}})
    case = build_cases(task)[0]
    assert case.chamfer_end < 0.0
    insertion = InsertionTask.of(model, task, [case])
    s = constant_speed_strategy(insertion, 1e-3)
    r = insertion.responses(s.t, s.z)[0]
    assert r.z[-1] == pytest.approx(insertion.final_depth)
    assert np.all(r.w == 0.0) and np.all(r.normal == 0.0)
    assert insertion.verdict(s.t, s.z).safe


def test_energy_is_conserved_in_the_hole_and_bounds_every_later_load(model):
    """Without joint damping and with no Hunt–Crossley damping on the walls, once z is
    held below the chamfer the contacted arm's energy stays constant (the contact is a
    potential in Δ = J0 q and acts through J0ᵀ); and every load simulated later stays below
    the bound computed from that energy."""
    task = load_task(**{"contact.damping_s_m": 0.0})
    case = build_cases(task)[0]
    insertion = InsertionTask.of(model, task, [case])
    s = constant_speed_strategy(insertion, 3e-3)
    r = insertion.responses(s.t, s.z)[0]
    held = r.t >= s.t[-1]
    E = r.energy[held]
    assert np.ptp(E) <= 1e-6 * E.mean()
    bound = insertion.rule.bound_problem(case).bound(float(E[0]))
    assert np.all(r.normal[held].max(axis=0) <= bound.normal * (1 + 1e-9))
    assert np.abs(r.w[held, 2]).max() <= bound.load[2] * (1 + 1e-9)


def test_wall_bound_of_a_case_does_not_depend_on_its_batch(model):
    """The bounds of several cases computed in one batch are, number for number, those each
    case gives alone (each is narrowed on its own), in either order; and a larger energy
    never gives a smaller bound (the energy set grows)."""
    task = load_task()
    C = model.J0 @ np.linalg.solve(model.K, model.J0.T)
    problems = [WallBoundProblem(c, contact_law(task), C, load_limits(task))
                for c in build_cases(task)[:4]]
    energies = [p.rest_energy + e for p, e in zip(problems, (2e-6, 5e-6, 1e-5, 3e-5))]
    alone = [p.bound(e, precision=1e-4) for p, e in zip(problems, energies)]
    together = bounds(problems[::-1], energies[::-1], precision=1e-4)[::-1]
    for a, b in zip(alone, together):
        assert a.ratio == b.ratio
        np.testing.assert_array_equal(a.normal, b.normal)
        np.testing.assert_array_equal(a.load, b.load)
    more = [p.bound(1.5 * e - 0.5 * p.rest_energy, precision=1e-4)
            for p, e in zip(problems, energies)]
    assert all(m.ratio > a.ratio for m, a in zip(more, alone))


def test_wall_bound_against_an_independent_search(model):
    """The bound on each wall's force over U(Δ) ≤ E, against the largest force found on
    20 000 rays from the rest to the set's boundary (each force is convex in Δ, so its
    maximum lies on the boundary): none exceeds the bound, the best comes within 0.2 % of
    it. Case d presses two walls at rest, and the largest force on one of them comes with
    the peg rotated, one corner lifted."""
    task = load_task()
    case = build_cases(task)[3]
    C = model.J0 @ np.linalg.solve(model.K, model.J0.T)
    P = WallBoundProblem(case, contact_law(task), C, load_limits(task))
    E = P.rest_energy + 5e-6
    bound = P.bound(E)
    rng = np.random.default_rng(1)
    rays = rng.normal(size=(20000, 3))
    rays = (rays / np.linalg.norm(rays, axis=1, keepdims=True)) @ np.linalg.cholesky(C).T
    lo, hi = np.zeros(len(rays)), np.full(len(rays), 1.0)

    def energy(s: np.ndarray) -> np.ndarray:
        return P._evaluate(P.rest + s[:, None] * rays, np.zeros(len(s)),
                           np.zeros((len(s), 8)))[3]

    while np.any(energy(hi) < E):
        hi = np.where(energy(hi) < E, 2.0 * hi, hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        inside = energy(mid) <= E
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    edge = P.rest + lo[:, None] * rays
    found = np.array([P.loads_at(d)[:4] for d in edge]).max(axis=0)
    assert np.all(found <= bound.normal * (1 + 1e-9))
    pressed = bound.normal > 1.0
    np.testing.assert_allclose(found[pressed], bound.normal[pressed], rtol=2e-3)


def test_rigid_infeasible_constant_speed_overloads_the_parts(model, case_a_plan):
    """Constant speed H/T_min breaks the rigid compatibility at first contact (SPEC §4); with
    the compliant contact that violation is a load above the allowable one."""
    task, case, profile = case_a_plan
    z = constant_speed(profile.t, case.depth, profile.crossing)
    r = simulate_contact(model, [case], contact_law(task), load_limits(task), profile.t, z)[0]
    assert r.peak_ratio > 1.0


def test_bad_contact_law_is_refused():
    with pytest.raises(InputError, match="stiffness_N_m"):
        ContactLaw(stiffness=0.0, damping=0.2, friction=0.0)
    with pytest.raises(InputError, match="task.contact.damping_s_m: must not be negative"):
        load_task(**{"contact.damping_s_m": -1.0})
    with pytest.raises(InputError, match="task.hole.clearance_m: must not be negative"):
        load_task(**{"hole.clearance_m": -1e-6})


def test_a_profile_arriving_from_above_the_chamfer(model, case_a_plan):
    """Started 10 µm above first contact at 5 mm/s, the robot stays at rest and unloaded until
    z = 0; from there the loads are those of the same speed started at first contact."""
    task, case, _ = case_a_plan
    v, lead = 5e-3, 10e-6
    t = np.linspace(0.0, 6e-3, 601)
    law, limits = contact_law(task), load_limits(task)
    above = simulate_contact(model, [case], law, limits, t, v * t - lead)[0]
    at = simulate_contact(model, [case], law, limits, t, v * t)[0]
    before = above.t < lead / v - 1e-12
    assert np.all(above.w[before] == 0.0) and np.all(above.x[before] == 0.0)
    shifted = np.interp(at.t, above.t - lead / v, above.reaction)
    inside = at.t <= above.t[-1] - lead / v
    np.testing.assert_allclose(shifted[inside], at.reaction[inside], atol=1e-6 * at.reaction.max())


def test_gripper_give_in_series_with_the_face():
    """A massless gripper spring C between hand (held still) and peg: the face force solves
    F = k_c tan α (z − tan α C F) (the peg gives by C F toward alignment), found here by root
    finding, and must be what the contact law returns."""
    from scipy.optimize import brentq

    task = load_task(chamfer_deg=30.0)
    case = build_cases(task)[0]
    law = ContactLaw(stiffness=1e7, damping=0.0, friction=0.0)
    C, z = 8e-7, 3e-6
    t = case.tan_alpha
    F = brentq(lambda f: f - law.stiffness * t * (z - t * C * f), 0.0, 1e3, xtol=1e-14)
    out = np.array(contact_loads(case, law, gripper=C)(np.zeros(3), np.zeros(3), [z, 0.0]))
    assert out[0, 0] == pytest.approx(F, rel=1e-12)
