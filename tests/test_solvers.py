"""The rigid NLP's derivatives and solvers: the stage-by-stage Jacobian and Hessian against
CasADi's differentiation of the whole NLP, FATROP against IPOPT on the same problem, and a
command that loads only what it runs."""

from __future__ import annotations

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import ROOT

from models.scara import ScaraModel
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.min_time import MinTimePlanner, collocated_cases
from ocp.rigid_plan.transcription import MinTimeTranscription
from ocp.sweep import point_inputs

AWAY = {"hole.elbow": 1, "hole.x_m": -0.08201074796187513, "hole.y_m": 0.4902176005086436}


def _point(chamfer: float = 45.0, mu: float = 0.0, **extra):
    task, robot = point_inputs({"chamfer_deg": chamfer, "mu": mu, **extra}, None, None)
    model = ScaraModel(robot)
    cases = build_cases(task)
    return model, cases, plan_baseline(model, cases)


def _whole_graph_derivatives(nlp: MinTimeTranscription) -> tuple[ca.Function, ca.Function]:
    """IPOPT's own Jacobian and Hessian of the Lagrangian, from CasADi's differentiation of
    the whole NLP graph."""
    o = nlp.opti
    f = ca.Function("nlp", [o.x, o.p], [o.f, o.g], ["x", "p"], ["f", "g"])
    return (f.factory("whole_jac_g", ["x", "p"], ["g", "jac:g:x"]),
            f.factory("whole_hess_l", ["x", "p", "lam:f", "lam:g"], ["triu:hess:gamma:x:x"],
                      {"gamma": ["f", "g"]}))


@pytest.mark.parametrize("linear, compliance", [(True, 0.0), (False, 0.0), (False, 4e-7)])
def test_stagewise_derivatives_equal_those_of_the_whole_graph(robot, linear, compliance):
    """The Jacobian and the Hessian assembled from one stage's derivatives (the collocation,
    the crossing rule with and without the gripper's load-dependent branches, the double
    integrator) equal CasADi's of the whole NLP, pattern and values, at a random point."""
    model = ScaraModel(robot.replace(gripper_compliance=compliance))
    cases = build_cases(load_task())
    nlp = MinTimeTranscription(collocated_cases(model, cases, linear), 5e-5, 7e-3, N=8,
                               solver="ipopt-stagewise")
    J, H = nlp.derivative("nlp_jac_g"), nlp.derivative("nlp_hess_l")
    J_ref, H_ref = _whole_graph_derivatives(nlp)
    o = nlp.opti
    rng = np.random.default_rng(3)
    x, p, lam = rng.random(o.nx), rng.random(o.np), rng.standard_normal(o.ng)
    for got, ref in ((J(x, p)[1], J_ref(x, p)[1]), (H(x, p, 1.0, lam), H_ref(x, p, 1.0, lam))):
        assert got.sparsity() == ref.sparsity()
        scale = float(ca.mmax(ca.fabs(ref)))
        assert float(ca.mmax(ca.fabs(got - ref))) <= 1e-13 * scale


def test_fatrop_solves_the_nlp_ipopt_solves():
    """FATROP on the same NLP laid out stage by stage reaches IPOPT's T within the two
    solvers' tolerance (tol 1e-8 each; measured 1.2e-8), on the default task, where both
    certify the baseline, and at the hole of MODEL.md §17."""
    for extra in ({}, AWAY):
        model, cases, b = _point(**extra)
        # IPOPT to its own tol: at §17's hole its "acceptable level" stop (15 iterations
        # within 1e-6) left T 2e-7 above FATROP's
        plans = {solver: MinTimePlanner(model, cases, b.H, b.reference.crossing, N=20,
                                        linear=True, solver=solver, options=options).plan(b)
                 for solver, options in (("ipopt", {"ipopt.acceptable_iter": 0}),
                                         ("fatrop", None))}
        assert all(r.solution.success for r in plans.values()), plans["fatrop"].status
        assert plans["fatrop"].T_nlp == pytest.approx(plans["ipopt"].T_nlp, rel=1e-7)
        assert plans["fatrop"].certified == plans["ipopt"].certified
    assert plans["ipopt"].T_nlp < 0.9 * b.reference.crossing   # §17: the optimiser's gain


def test_a_retargeted_fatrop_planner_solves_as_a_fresh_build_does():
    model_a, cases_a, b_a = _point(45.0, 0.0)
    model_b, cases_b, b_b = _point(35.0, 0.2)

    def planner(model, cases, b):
        return MinTimePlanner(model, cases, b.H, b.reference.crossing, N=20, linear=True,
                              solver="fatrop")

    fresh = planner(model_b, cases_b, b_b).plan(b_b)
    reused = planner(model_a, cases_a, b_a)
    reused.plan(b_a)
    reused.retarget(model_b, cases_b, b_b.H, b_b.reference.crossing)
    again = reused.plan(b_b)
    assert fresh.solution.success and again.solution.success
    assert again.T_nlp == pytest.approx(fresh.T_nlp, rel=1e-9)
    # the same values, so the same path in exact arithmetic; rounding (folded constants
    # against parameters, the platform's BLAS) may move IPOPT by an iteration or two
    assert abs(again.solution.iterations - fresh.solution.iterations) <= max(
        2, fresh.solution.iterations // 10)


def test_fatrop_refuses_what_it_cannot_take(robot):
    model = ScaraModel(robot.replace(gripper_compliance=4e-7))
    cases = build_cases(load_task())
    with pytest.raises(ValueError, match="compliant gripper"):
        MinTimeTranscription(collocated_cases(model, cases), 5e-5, 7e-3, N=8, solver="fatrop")
    with pytest.raises(ValueError, match="solver"):
        MinTimeTranscription(collocated_cases(model, cases), 5e-5, 7e-3, N=8, solver="mumps")


def test_the_main_command_loads_no_plotting_and_no_interpolation_before_it_runs():
    """Importing the command (as --help does) loads neither matplotlib nor the scipy
    subpackages the plan uses later, nor the contact validation and the cycle's planners."""
    heavy = ("matplotlib", "scipy.interpolate", "scipy.integrate", "scipy.optimize",
             "ocp.contact_plan.validation", "ocp.contact_plan.comparison")
    code = ("import sys, studies.min_time; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == ""
