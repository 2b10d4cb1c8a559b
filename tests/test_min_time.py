"""The minimum-time problem: an analytic optimum, the paper's certificate, the verification,
the z-axis limits, the fallback and the command line."""

from __future__ import annotations

import csv
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import yaml
from conftest import COMPARISON, ROOT

from models.robot import load_robot
from models.scara import ScaraModel
from models.simulation import state_scale
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.validation import validate_in_contact
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.min_time import MinTimePlanner
from ocp.rigid_plan.transcription import CollocatedCase, Guess, MinTimeTranscription
from ocp.rigid_plan.verification import simulate_dop853, verify
from ocp.sweep import point_inputs

# --------------------------------------------------------------------------------------------
# An analytic optimum solved by the same transcription
# --------------------------------------------------------------------------------------------


def spring_mass(m: float, k: float, F: float, d: float) -> CollocatedCase:
    """One mode, m ẍ + k x = w with 0 ≤ w ≤ F; its "allowable insertion" is the deflection x,
    its depth d. Reaching x = d from rest takes at best t* = arccos(1 − k d / F)/ω: the
    impulse response sin(ωt)/(mω) is ≥ 0 up to π/ω, so the full step is optimal."""
    x = ca.SX.sym("x", 2)
    xdot = ca.SX.sym("xdot", 2)
    w = ca.SX.sym("w", 1)
    implicit = ca.Function("spring_mass", [x, xdot, w],
                           [ca.vertcat(xdot[0] - x[1], m * xdot[1] + k * x[0] - w)])
    scale = np.array([d, d * np.sqrt(k / m)])
    return CollocatedCase("spring", implicit, np.zeros(2), scale, np.array([scale[1], k * d]),
                          np.array([0.0]), np.array([F]), ca.Function("b", [x], [x[0]]), d)


@pytest.mark.parametrize("degree", [2, 3])
def test_spring_mass_minimum_time_matches_closed_form(degree):
    m, k, F, d = 0.5, 2000.0, 30.0, 0.009          # k d / F = 0.6
    omega = np.sqrt(k / m)
    t_star = np.arccos(1.0 - k * d / F) / omega
    case = spring_mass(m, k, F, d)
    N = 100
    nlp = MinTimeTranscription([case], H=d, T_ref=t_star, N=N, degree=degree)
    T0 = 1.3 * t_star                                 # a feasible but slow start
    t = np.linspace(0.0, T0, N + 1)
    inner = nlp.collocation_times(T0)

    def states(s):
        return np.stack([F / k * (1 - np.cos(omega * s)), F / (m * omega) * np.sin(omega * s)], -1)

    z = np.zeros(N + 1)
    z[-1] = d
    guess = Guess(T=T0, z=z, v=np.zeros(N + 1), u=np.zeros(N), x=[states(t)],
                  x_inner=[states(inner)], w=[np.full((N, 1), F)])
    sol = nlp.solve(guess, [N])
    assert sol.success, sol.status
    assert sol.T == pytest.approx(t_star, rel=1e-6)   # measured: 9e-8 (degree 2), 1e-7 (3)
    assert np.all(sol.w[0] >= F * (1 - 1e-4))        # bang (the barrier keeps it a hair inside)


# --------------------------------------------------------------------------------------------
# The default task: two chamfers, both load modes
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plans(model):
    """Baseline, optimum and verifications at 30° and 45°, contact and lateral load modes."""
    out = {}
    for mode in ("contact", "lateral"):
        for chamfer in (30.0, 45.0):
            cases = build_cases(load_task(chamfer_deg=chamfer, **{"loads.mode": mode}))
            b = plan_baseline(model, cases)
            # as the command line: the nonlinear robot, N = 100
            planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=100)
            r = planner.plan(b)
            cache: dict = {}
            checks = {p.name: verify(model, cases, p, cache=cache)
                      for p in (b.min_curve, b.constant_speed, r.profile)}
            out[(chamfer, mode)] = (cases, b, r, checks)
            # the compliant-contact validation, as the command line reports it
            task = load_task(chamfer_deg=chamfer, **{"loads.mode": mode})
            insertion = InsertionTask.of(model, task, cases)
            peak = {p.name: validate_in_contact(insertion, p).peak_ratio.max()
                    for p in (b.min_curve, b.constant_speed)}
            peak["optimal"] = (peak["min_curve"] if np.array_equal(r.profile.z, b.min_curve.z)
                               else validate_in_contact(insertion, r.profile).peak_ratio.max())
            COMPARISON.append({
                "peak_min": peak["min_curve"], "peak_opt": peak["optimal"],
                "peak_const": peak["constant_speed"],
                "chamfer": chamfer, "mode": mode, "T_min": b.reference.crossing,
                "T_opt": r.crossing, "gain": 1 - r.crossing / b.reference.crossing,
                "nlp_rel": r.T_nlp / b.reference.crossing - 1,
                "iterations": r.solution.iterations, "solve_s": r.solution.solve_s,
                "viol_min": checks["min_curve"].max_violation,
                "viol_opt": checks["optimal"].max_violation,
                "viol_const": checks["constant_speed"].max_violation,
                "status": r.solution.status})
    return out


CONFIGS = [(30.0, "contact"), (45.0, "contact"), (30.0, "lateral"), (45.0, "lateral")]


@pytest.mark.parametrize("config", CONFIGS)
def test_optimum_certifies_the_paper_profile(plans, config):
    """Under virtual loads the cases decouple and the worst case's step is time-optimal
    (SPEC §5): IPOPT itself succeeds (no hidden fallback), its end time is not below T_min
    by more than ten times the certificate's resolution (measured: 9.2e-8 to 9.4e-8 above
    it at the four configurations), so the baseline is handed
    out as *certified*, the min-curve sample for sample. "Never worse than the baseline"
    would hold here by construction (the fallback); the certificate is what is tested, and
    the optimiser's quality where it does beat the baseline is tested away from the
    default configuration below."""
    _, b, r, _ = plans[config]
    assert r.solution.success and not r.fallback, r.status
    assert r.T_nlp == pytest.approx(b.reference.crossing, rel=1e-6)
    assert r.certified and "the baseline is optimal" in r.status
    assert r.crossing == b.reference.crossing
    np.testing.assert_array_equal(r.profile.z, b.min_curve.z)


@pytest.mark.parametrize("config", CONFIGS)
def test_reported_profiles_pass_verification(plans, config):
    _, b, r, checks = plans[config]
    for name in ("min_curve", "optimal"):
        assert checks[name].max_violation < 1e-9, name
        assert checks[name].max_load_violation == 0.0, name
        assert checks[name].grid_points >= 10 * (len(r.profile.t) - 1)
    # constant speed breaks the compatibility at first contact (Fig. 14a), by microns
    assert checks["constant_speed"].max_violation > 1e-6


def test_dop853_agrees_with_cvodes(plans, model):
    """The verification's integrator against the planner's: the constant-speed violation
    computed by both, and a step response sample by sample."""
    cases, b, _, checks = plans[(45.0, "contact")]
    np.testing.assert_allclose(checks["constant_speed"].violation, b.constant_speed_violation,
                               rtol=1e-6, atol=1e-13)
    r = b.responses[b.worst]
    x = simulate_dop853(model, b.min_curve.loads, r.t)[b.worst]
    # relative to the states' typical sizes (both integrators' tolerances are set on those)
    assert np.max(np.abs(x - r.response.x) / state_scale(model)) < 1e-8


def test_nonlinear_and_linearised_optimiser_agree(model):
    """Deflections are µrad: the linearised model's T* within 0.1 % of the nonlinear one's."""
    cases = build_cases(load_task())
    b = plan_baseline(model, cases)
    T = {}
    for linear in (False, True):
        planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=30, linear=linear)
        guess, nodes = planner.guess(b, np.inf, np.inf)
        sol = planner.nlp.solve(guess, nodes)
        assert sol.success, sol.status
        T[linear] = sol.T
    assert T[True] == pytest.approx(T[False], rel=1e-3)


def test_failed_solve_returns_the_baseline(model):
    cases = build_cases(load_task())
    b = plan_baseline(model, cases)
    planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=20, linear=True,
                             options={"ipopt.max_iter": 1})
    r = planner.plan(b)
    assert r.fallback and "baseline returned" in r.status
    np.testing.assert_array_equal(r.profile.z, b.reference.z)
    assert r.crossing == b.reference.crossing


# --------------------------------------------------------------------------------------------
# z-axis limits
# --------------------------------------------------------------------------------------------


def test_limited_baseline_obeys_the_limits_and_the_crossing_rule(model):
    v_max, a_max = 0.5, 2.0
    cases = build_cases(load_task())
    b = plan_baseline(model, cases, v_max=v_max, a_max=a_max)
    ref = b.reference
    assert ref is not b.min_curve
    # the insertion is a double integrator on the uniform samples (10 µs); the samples added
    # at the min-curve's crossing times lie on its chords
    on_grid = np.abs(ref.t / 1e-5 - np.round(ref.t / 1e-5)) < 1e-6
    keep = on_grid & (ref.t <= ref.crossing)
    t, z = ref.t[keep], ref.z[keep]
    h = np.diff(t)
    v = np.diff(z) / h                                 # mean speed per interval
    assert v.min() >= -1e-12 and v.max() <= v_max * (1 + 1e-9)
    # piecewise-constant acceleration: the mean speeds change by at most a_max·(h_k+h_k+1)/2
    dv = np.diff(v) / ((h[1:] + h[:-1]) / 2)
    assert np.abs(dv).max() <= a_max * (1 + 1e-6)
    assert ref.crossing >= b.min_curve.crossing        # never faster than the unlimited one
    assert z.max() <= b.H * (1 + 1e-12)
    assert np.all(z <= b.min_curve.on(t) + 1e-15)
    assert verify(model, cases, ref).max_violation < 1e-12


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studies.min_time", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_cli_writes_the_spec_files(tmp_path):
    out = tmp_path / "mt"
    p = run_cli("--chamfer", "45", "-N", "40", "--out", str(out), "--quiet", "--no-recommended")
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in out.iterdir()) == [
        "fig_allowable_profiles.png", "fig_optimal_loads.png", "loads.csv", "profiles.csv",
        "summary.yaml"]
    s = yaml.safe_load((out / "summary.yaml").read_text())
    for key in ("chamfer_deg", "task", "cases", "worst_case", "H_m", "min_curve",
                "constant_speed", "optimal", "software"):
        assert key in s
    for key in ("crossing_s", "iterations", "solve_s", "status", "max_violation_m", "fallback"):
        assert key in s["optimal"]
    assert s["worst_case"] == "a"
    assert not s["optimal"]["fallback"]     # else "never worse" holds by construction
    assert s["optimal"]["crossing_s"] <= s["min_curve"]["crossing_s"] * (1 + 1e-6)
    assert s["optimal"]["max_violation_m"] < 1e-9
    # the constant speed is H / T_min
    assert s["constant_speed"]["speed_m_s"] == pytest.approx(s["H_m"] / s["min_curve"]["crossing_s"])
    header = (out / "profiles.csv").read_text().splitlines()[0]
    assert header == "t_s,z_min_curve_m,z_constant_speed_m,z_optimal_m"
    assert (out / "loads.csv").read_text().splitlines()[0] == "t_s,case,Fx_N,Fy_N,tau_z_Nm"
    # the compliant-contact validation of every profile: constant speed breaks the rigid
    # compatibility at first contact, so under contact it overloads case a
    cv = s["contact_validation"]
    assert cv["stiffness_N_m"] == s["task"]["contact"]["stiffness_N_m"]["value"]   # nominal
    for name in ("min_curve", "constant_speed", "optimal"):
        assert set(cv[name]["cases"]) == set(s["cases"])
        for per_case in cv[name]["cases"].values():
            assert {"peak_load", "peak_ratio", "in_hole_s", "later_bound_ratio"} <= set(per_case)
    assert cv["constant_speed"]["cases"]["a"]["peak_ratio"] > 1.0
    # at 45° without friction N_max sin α = 25 N = Fx_N: on a face both load modes give the
    # same ratio, on a wall (normal force = lateral force) the contact mode's is sin α of it
    a = cv["constant_speed"]["cases"]["a"]["simulated_peak_ratio_by_mode"]
    assert np.sin(np.pi / 4) * a["lateral"] <= a["contact"] <= a["lateral"] * (1 + 1e-12)
    assert cv["constant_speed"]["safe"] is False and "UNSAFE" in cv["constant_speed"]["finding"]


def test_cli_without_figures_or_contact_writes_the_same_numbers(tmp_path):
    """--no-figures leaves out the two PNGs and nothing else; --no-contact leaves out the
    summary's contact_validation section and nothing else (the same plan, to the digit)."""
    full, bare = tmp_path / "full", tmp_path / "bare"
    for out, extra in ((full, ["--no-recommended"]), (bare, ["--no-figures", "--no-contact"])):
        p = run_cli("--chamfer", "45", "-N", "40", "--out", str(out), "--quiet", *extra)
        assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in bare.iterdir()) == ["loads.csv", "profiles.csv",
                                                      "summary.yaml"]
    assert {"fig_allowable_profiles.png", "fig_optimal_loads.png"} <= {
        f.name for f in full.iterdir()}
    for name in ("loads.csv", "profiles.csv"):
        assert (bare / name).read_text() == (full / name).read_text()
    a, b = (yaml.safe_load((d / "summary.yaml").read_text()) for d in (full, bare))
    assert "contact_validation" in a and "contact_validation" not in b
    for s in (a, b):
        s.pop("contact_validation", None)
        for key in ("build_s", "solve_s"):       # wall times
            s["optimal"].pop(key)
    assert a == b


@pytest.mark.parametrize("args, status, field", [
    (("-N", "2"), 2, "-N"),
    (("--chamfer", "95"), 2, "chamfer_deg"),
])
def test_cli_bad_input(tmp_path, args, status, field):
    out = tmp_path / "mt"
    p = run_cli(*args, "--out", str(out))
    assert p.returncode == status
    assert field in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_infeasible(tmp_path):
    task = tmp_path / "task.yaml"
    task.write_text("misalignment:\n  d_m: 0.01\n")
    out = tmp_path / "mt"
    p = run_cli("--task", str(task), "--out", str(out), "--quiet")
    assert p.returncode == 3
    assert p.stderr.startswith("infeasible:") and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_optimum_under_z_axis_limits_is_admissible(model, robot):
    """With the robot file's z-axis limits the optimiser starts from the limited baseline and
    never hands out anything slower or unverified."""
    cases = build_cases(load_task())
    b = plan_baseline(model, cases, v_max=robot.v_max, a_max=robot.a_max)
    planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=50, linear=True)
    r = planner.plan(b)
    assert r.solution.success and not r.fallback, r.status
    assert r.crossing <= b.reference.crossing * (1 + 1e-6)
    check = verify(model, cases, r.profile)
    assert check.max_violation < 1e-9 and check.max_load_violation == 0.0
    z = r.profile.z[r.profile.t <= r.crossing]
    assert np.all(np.diff(z) >= -1e-15)


# --------------------------------------------------------------------------------------------
# Away from the paper's configuration the full step is not always optimal
# --------------------------------------------------------------------------------------------

AWAY = {"hole.elbow": 1, "hole.x_m": -0.08201074796187513, "hole.y_m": 0.4902176005086436}


def away_from_default():
    task, robot = point_inputs(AWAY, None, None)
    model = ScaraModel(robot)
    cases = build_cases(task)
    return model, cases, plan_baseline(model, cases)


def test_optimum_beats_the_paper_profile_away_from_the_default_configuration():
    """With the hole at (−0.082, 0.490) m the robot's coupling makes partial loads faster
    than the full step for the worst case (f): the optimiser's profile crosses about 15 %
    earlier than the min-curve, and the independent DOP853 re-simulation confirms it obeys
    the crossing rule and the load bounds."""
    model, cases, b = away_from_default()
    r = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=100).plan(b)
    assert r.solution.success and not r.fallback and not r.certified, r.status
    # MODEL.md §17: 8.252 -> 6.973 ms, 15.5 % (the min-curve is not optimal here)
    assert 1.0 - r.crossing / b.reference.crossing == pytest.approx(0.155, abs=0.01)
    # the handed-out profile reaches what the NLP found, not merely "below the baseline"
    assert r.crossing == pytest.approx(r.T_nlp, rel=1e-3)
    check = verify(model, cases, r.profile)
    assert check.max_violation < 1e-9 and check.max_load_violation == 0.0


def test_an_optimum_that_cannot_be_sampled_admissibly_falls_back_to_the_baseline():
    """At N = 40 the same point's optimal loads give a profile that the sampler cannot make
    admissible: the baseline is handed out, and the status says why."""
    model, cases, b = away_from_default()
    r = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=40).plan(b)
    assert r.fallback and "could not be sampled" in r.status
    assert r.crossing == b.reference.crossing
    assert np.array_equal(r.profile.z, b.reference.z)


# --------------------------------------------------------------------------------------------
# A compliant gripper: the peg's deflection is the hand's plus C_g [Fx, Fy, 0]
# --------------------------------------------------------------------------------------------


def test_gripper_give_shortens_the_crossing_by_the_static_offset(robot):
    """Case a under its full step Fx: with a gripper of compliance C the peg leads the hand
    by C Fx, so it crosses when the rigid gripper's hand deflection reaches d − C Fx;
    that time is found here on the rigid-gripper step response itself."""
    C = 20e-6 / 25.0                                    # 20 µm of give at the allowable 25 N
    case = build_cases(load_task())[0]
    stiff = ScaraModel(robot)
    soft = ScaraModel(robot.replace(gripper_compliance=C))
    rigid = plan_baseline(stiff, [case])
    # g_a = tan α Δx for case a (D = dx): the level d − C Fx of Δx is tan α (d − C Fx) of g
    target = case.tan_alpha * (case.misalignment[0] - C * case.allowable[0])
    expected = rigid.responses[0].first_reach(target)
    b = plan_baseline(soft, [case])
    assert b.step_crossing[0] == pytest.approx(expected, abs=1e-9)
    assert b.step_crossing[0] < rigid.step_crossing[0] - 1e-4


def test_optimum_with_a_compliant_gripper_is_verified(robot):
    """The transcription's load-dependent branches (the gripper's give jumps with the load at
    a node) on the default task: never worse than the baseline, and verified."""
    model = ScaraModel(robot.replace(gripper_compliance=4e-7))
    cases = build_cases(load_task())
    b = plan_baseline(model, cases)
    r = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=60).plan(b)
    assert r.solution.success and not r.fallback, r.status
    assert r.crossing <= b.reference.crossing * (1 + 1e-6)
    check = verify(model, cases, r.profile)
    assert check.max_violation < 1e-9 and check.max_load_violation == 0.0


def test_cli_hands_out_the_recommended_plan(tmp_path):
    """The main command's recommended plan (case h alone, the box's corner, at the nominal
    values to keep it short: planned on it alone the optimum overloads the rest of the box, so
    the exchange adds the box's worst points as scenarios), resampled at a 2 kHz servo rate
    and safe over the misalignment box (searched): recommended.csv runs from rest at
    the approach height (z = −height) to rest at the final depth, its speed and acceleration
    within the z axis's limits, its chords' slopes as ż; the summary's verdict is the rule's on
    those very samples; the last line printed is the plan's instruction."""
    from ocp.contact_plan.insertion import InsertionTask

    task_file = tmp_path / "task.yaml"
    task_file.write_text(yaml.safe_dump({"cases": {
        "h": {"label": "the box's corner", "dx": 1, "dy": 1, "dtheta": 1}}}))
    out = tmp_path / "mt"
    p = run_cli("--task", str(task_file), "--nominal", "-N", "40", "--servo-hz", "2000",
                "--no-figures", "--out", str(out))
    assert p.returncode == 0, p.stderr
    last, before = p.stdout.strip().splitlines()[-1], p.stdout.strip().splitlines()[-2]
    assert last.startswith("recommended: program recommended.csv")
    assert "cases and scenarios it was planned over (verified)" in last
    assert last.endswith("climbs: searched, not proven)")
    s = yaml.safe_load((out / "summary.yaml").read_text())["recommended"]
    # the box searched against the very plan handed out: its line says what its summary holds
    box = s["robustness"]
    assert box["samples"] == 256 and "h" in box["cases"]
    assert box["safe"] and box["worst"]["ratio"] <= 1.0
    assert box["worst"]["exact"]["peak_ratio"] <= 1.0
    assert box["worst"]["exact"]["later_bound_ratio"] <= 1.0
    assert before.startswith("safe over: misalignment box")
    assert f"worst found {box['worst']['ratio']:.3f}" in before
    assert f"at most {box['worst']['ratio']:.3f} over the misalignment box" in last
    with (out / "box_samples.csv").open() as fh:
        sampled = list(csv.DictReader(fh))
    assert len(sampled) == 256
    assert max(float(r["ratio"]) for r in sampled) == pytest.approx(
        box["ratio_quantiles"]["max"], rel=1e-8)
    exchange = s["exchange"]          # the last round the search found safe is handed out
    assert exchange["converged"] and exchange["cycle_s"] == pytest.approx(s["cycle_s"], rel=1e-12)
    assert any(r["exceed"] == 0 and r["cycle_s"] == exchange["cycle_s"]
               for r in exchange["rounds"])
    assert s["verdict"] == "safe" and s["worst_ratio"] <= 1.0 and s["servo_hz"] == 2000
    with (out / "recommended.csv").open() as fh:
        rows = np.array([[float(v) for v in r] for r in list(csv.reader(fh))[1:]])
    t, z, zdot = rows.T
    task = load_task(task_file)
    insertion = InsertionTask.of(ScaraModel(load_robot()), task, build_cases(task))
    assert z[0] == pytest.approx(-task.approach_height) and t[0] == 0.0
    assert z[-1] == pytest.approx(insertion.final_depth, rel=1e-9)
    chord = np.diff(t) > 1e-6          # the printed digits resolve chords longer than 1 µs
    np.testing.assert_allclose(zdot[:-1][chord], (np.diff(z) / np.diff(t))[chord], rtol=1e-6,
                               atol=1e-12)
    assert zdot.max() <= insertion.v_max * (1 + 1e-6)
    # the contact part at the servo rate, judged again here: case h's verdict the summary's
    contact = t >= s["approach_s"] - 1e-12
    tc = t[contact] - s["approach_s"]
    again = insertion.verdict(tc, np.maximum(z[contact], 0.0))
    h = again.cases[0]
    assert again.safe and max(h.peak_ratio, h.bound.ratio) == pytest.approx(
        s["ratio_per_case"]["h"], rel=1e-3)
