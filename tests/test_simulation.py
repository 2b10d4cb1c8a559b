"""Responses of the compliant robot: a conservation law, a second integrator (scipy DOP853),
and the closed-form modal solution of the linearised model."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import hand_axes, hand_point
from scipy.integrate import solve_ivp
from scipy.linalg import eigh

from models.scara import ScaraModel, robot_numbers
from models.simulation import LoadHistory, Simulator, simulator_for, state_scale, step_response

T_STEP = 0.01            # s: longer than every default crossing time (about 7.2 ms)
LOADS = {                # the step loads of the paper's cases (SPEC §2-3 defaults)
    "Fx": np.array([25.0, 0.0, 0.0]),
    "Fy": np.array([0.0, 25.0, 0.0]),
    "tau": np.array([0.0, 0.0, 0.5]),
    "all": np.array([25.0, 25.0, 0.5]),
}


def dop853(model, x0, w, t_eval, rtol=1e-12, ode=None):
    """An independent integration of model.ode (evaluated numerically) with scipy."""
    f = ode or model.ode

    def rhs(_t, x):
        return np.array(f(x, w)).ravel()

    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), np.asarray(x0, float), method="DOP853",
                    rtol=rtol, atol=1e-20, t_eval=t_eval)
    assert sol.success, sol.message
    return sol.y.T


def modal_step(model, w, t):
    """Closed form of M0 q̈ + K q = J0ᵀ w from rest: mass-normalised modes of (K, M0)."""
    lam, Phi = eigh(model.K, model.M0)          # Φᵀ M0 Φ = I, Φᵀ K Φ = diag(ω²)
    om = np.sqrt(lam)
    b = Phi.T @ (model.J0.T @ w)
    q = (Phi * (b / om**2)) @ (1.0 - np.cos(np.outer(om, t)))
    dq = (Phi * (b / om)) @ np.sin(np.outer(om, t))
    return np.vstack([q, dq]).T


@pytest.fixture(scope="module")
def t_grid():
    return np.linspace(0.0, T_STEP, 1001)


@pytest.fixture(scope="module")
def responses(model, t_grid):
    return {k: step_response(model, w, t_grid) for k, w in LOADS.items()}


@pytest.fixture(scope="module")
def linear_responses(model, t_grid):
    return {k: step_response(model, w, t_grid, linear=True) for k, w in LOADS.items()}


# --- conservation of energy ----------------------------------------------------------------

@pytest.mark.parametrize("x0, duration", [
    # deflections of the size the loads produce, over the responses study's 20 ms
    (np.r_[1e-4, -2e-4, 3e-4, 0.01, 0.02, -0.03], 0.02),
    # large deflections and rates, where the Coriolis terms matter, over 10 ms (longer than
    # every crossing); CVODES's drift grows about linearly, ~5e-7/s here
    (np.r_[0.05, -0.08, 0.1, 1.0, -2.0, 3.0], 0.01),
], ids=["small", "large"])
def test_free_undamped_response_conserves_energy(model, x0, duration):
    assert np.all(np.array(model.robot.c) == 0.0)
    t = np.linspace(0.0, duration, 401)
    r = simulator_for(model).simulate(x0, LoadHistory.step(np.zeros(3), t[-1]), t)
    E = np.array(model.energy.map(len(t))(r.x.T)).ravel()
    drift = np.abs(E - E[0]).max() / E[0]
    assert drift < 1e-8
    # the response actually moves: many periods of the slowest mode's energy exchange
    assert np.abs(r.x[:, :3] - x0[:3]).max() > 0.1 * np.abs(x0[:3]).max()


def test_damped_free_response_energy_balance(robot):
    """With joint damping and no load, dE/dt = −q̇ᵀ C q̇ (Eqs. 5–7)."""
    m = ScaraModel(robot.replace(c=(20.0, 10.0, 0.5)))
    sim = Simulator(m.ode, state_scale(m))     # direct: avoids the id-keyed cache (see bug test)
    x0 = np.r_[2e-4, -3e-4, 1e-4, 0.0, 0.0, 0.0]
    t = np.linspace(0.0, 0.02, 20001)
    r = sim.simulate(x0, LoadHistory.step(np.zeros(3), t[-1]), t)
    E = np.array(m.energy.map(len(t))(r.x.T)).ravel()
    dq = r.x[:, 3:]
    power = np.einsum("ij,j,ij->i", dq, np.array(m.robot.c), dq)
    # Simpson-like accuracy is not needed: the trapezoid error is O(dt²) ≪ tolerance here
    dissipated = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
    assert E[-1] < 0.9 * E[0]                   # damping does act
    np.testing.assert_allclose(E, E[0] - dissipated, rtol=0, atol=1e-5 * E[0])


# --- second integrator ---------------------------------------------------------------------

@pytest.mark.parametrize("load", list(LOADS))
def test_step_response_matches_dop853(model, t_grid, responses, load):
    r = responses[load]
    np.testing.assert_array_equal(r.t, t_grid)
    np.testing.assert_array_equal(r.x[0], np.zeros(6))
    ref = dop853(model, np.zeros(6), LOADS[load], t_grid)
    err = np.abs(r.x - ref).max(axis=0) / np.abs(ref).max(axis=0)
    assert err.max() < 1e-6, err


def test_piecewise_loads_match_dop853_in_two_legs(model):
    """A load history with a switch between output samples: each piece acts on its interval."""
    t_switch = 3.3333e-3
    loads = LoadHistory(t=np.array([0.0, t_switch, 8e-3]),
                        w=np.array([[25.0, 0.0, 0.0], [0.0, 25.0, 0.5]]))
    t = np.linspace(0.0, 8e-3, 81)
    r = simulator_for(model).simulate(np.zeros(6), loads, t)
    assert np.any(np.isclose(r.t, t_switch, rtol=0, atol=1e-15))
    leg1_t = r.t[r.t <= t_switch]
    leg1 = dop853(model, np.zeros(6), loads.w[0], leg1_t)
    leg2_t = r.t[r.t >= t_switch]
    leg2 = dop853(model, leg1[-1], loads.w[1], leg2_t)
    ref = np.vstack([leg1, leg2[1:]])
    err = np.abs(r.x - ref).max(axis=0) / np.abs(ref).max(axis=0)
    assert err.max() < 1e-6, err


def test_state_between_samples_matches_dop853(model, responses):
    r = responses["all"]
    for s in (1.23456e-3, 4.4444e-3, 9.87654e-3):
        ref = dop853(model, np.zeros(6), LOADS["all"], np.array([0.0, s]))[-1]
        scale = np.abs(r.x).max(axis=0)
        assert (np.abs(r.state_at(s) - ref) / scale).max() < 1e-6


def test_one_interval_states_equal_the_spline_to_the_bit(model):
    """`interval_states` (the bisections' shortcut: one interval's cubic, summed term by term)
    gives scipy's CubicHermiteSpline to the bit, also in the second run of a piecewise load."""
    loads = LoadHistory(t=np.array([0.0, 3.3333e-3, 8e-3]),
                        w=np.array([[25.0, 0.0, 0.0], [0.0, 25.0, 0.5]]))
    r = simulator_for(model).simulate(np.zeros(6), loads, np.linspace(0.0, 8e-3, 81))
    rng = np.random.default_rng(3)
    for j in (0, 17, 33, 34, 60, len(r.t) - 2):
        s = r.t[j] + rng.uniform(0.0, 1.0, 40) * (r.t[j + 1] - r.t[j])
        assert np.array_equal(r.interval_states(j)(s), r.states_at(s))


def test_state_between_samples_within_hermite_error_bound(model):
    """The dense output against CVODES restarted from the sample below: within the cubic
    Hermite interpolant's error (ω h)⁴/384 of the fastest mode (relative to each state's
    largest magnitude), at three sample spacings."""
    w_max = model.natural_frequencies().max()
    for h in (1e-5, 2e-5, 5e-5):
        t = np.arange(0.0, 0.02 + h / 2, h)
        r = step_response(model, np.array([25.0, -25.0, 0.5]), t)
        scale = np.abs(r.x).max(axis=0)
        for s in np.linspace(3e-4, 0.0197, 13) + 0.37 * h:
            j = np.searchsorted(t, s) - 1
            ref = r.simulator.flow(r.x[j], r.w[j], s - t[j])
            assert (np.abs(r.state_at(s) - ref) / scale).max() <= 1.05 * (w_max * h) ** 4 / 384


# --- linearised response -------------------------------------------------------------------

@pytest.mark.parametrize("load", ["all", "tau"])
def test_linear_step_response_equals_modal_solution(model, t_grid, linear_responses, load):
    """Per state, relative to that state's largest magnitude."""
    assert np.all(np.array(model.robot.c) == 0.0)
    ref = modal_step(model, LOADS[load], t_grid)
    err = np.abs(linear_responses[load].x - ref).max(axis=0) / np.abs(ref).max(axis=0)
    assert err.max() < 2e-8, err


@pytest.mark.parametrize("load", ["Fx", "Fy"])
def test_linear_response_under_force_equals_modal_solution(model, t_grid, linear_responses, load):
    """Under a force alone joint 3 moves little; the error is measured against the largest
    joint deflection (rate), the scale on which the integrator controls its error."""
    ref = modal_step(model, LOADS[load], t_grid)
    x = linear_responses[load].x
    err_q = np.abs(x[:, :3] - ref[:, :3]).max() / np.abs(ref[:, :3]).max()
    err_dq = np.abs(x[:, 3:] - ref[:, 3:]).max() / np.abs(ref[:, 3:]).max()
    assert err_q < 1e-8 and err_dq < 1e-8


@pytest.mark.parametrize("load", list(LOADS))
def test_nonlinear_and_linear_step_responses_agree(responses, linear_responses, load):
    """The deflections are small (≤ 1.5 mrad), so the nonlinearity is a 1e-3 effect."""
    x, xl = responses[load].x, linear_responses[load].x
    err = np.abs(x - xl).max(axis=0) / np.abs(x).max(axis=0)
    assert err.max() < 1e-3, err


def test_exact_and_linear_outputs_agree(model, params, responses):
    """SPEC §1: ‖Δ_exact − Δ_lin‖/‖Δ_lin‖ ≤ 0.1 % over (x, y) for the paper's loads;
    Δ_exact typed from the forward kinematics."""
    r = responses["all"]
    p0 = hand_point(model.theta0, params)
    xh0, yh0 = hand_axes(model.theta0)
    lin = (model.J0 @ r.x[:, :3].T)[:2].T
    exact = np.array([[xh0 @ (hand_point(model.theta0 + q, params) - p0),
                       yh0 @ (hand_point(model.theta0 + q, params) - p0)] for q in r.x[:, :3]])
    n = np.linalg.norm(lin, axis=1)
    keep = n > 1e-3 * n.max()
    rel = np.linalg.norm(exact[keep] - lin[keep], axis=1) / n[keep]
    assert rel.max() <= 1e-3


# --- regressions ---

def test_simulator_cache_follows_the_model(robot):
    """Regression (models/simulation.py, simulator_for): the cache was keyed by id(model)
    without keeping the model alive, so a new model that got a freed model's id was
    integrated with the old model's equations (e.g. in an I2 sensitivity loop, ERRATA 1).
    Whether CPython reuses an id is the allocator's choice, so the test does not wait for it:
    it checks what makes the reuse harmless, every time. The simulator lives and dies with
    its model (nothing outside holds it, so no id can lead to it), it integrates that model's
    own ode, and the new model's step response matches an independent integration of it."""
    import gc
    import weakref

    w = np.array([25.0, 0.0, 0.0])
    t = np.linspace(0.0, 5e-3, 51)
    old = ScaraModel(robot.replace(I2=0.02))
    old_simulator = weakref.ref(simulator_for(old))
    assert simulator_for(old) is old_simulator()          # reused while the model lives
    del old
    gc.collect()
    assert old_simulator() is None, "a simulator outlived its model: something caches it"
    new = ScaraModel(robot.replace(I2=0.10))
    assert simulator_for(new).ode is new.ode
    np.testing.assert_array_equal(simulator_for(new).numbers, robot_numbers(new))
    r = step_response(new, w, t)
    ref = dop853(new, np.zeros(6), w, t, rtol=1e-10)
    err = np.abs(r.x - ref).max() / np.abs(ref).max()
    assert err < 1e-6, f"the step response of a new model (I2 = 0.10) differs from its own " \
                       f"equations by {err:.3g}"
    # and the premise: I2 = 0.02 and 0.10 respond differently, so a mix-up would show
    other = dop853(ScaraModel(robot.replace(I2=0.02)), np.zeros(6), w, t, rtol=1e-10)
    assert np.abs(other - ref).max() / np.abs(ref).max() > 1e3 * 1e-6
