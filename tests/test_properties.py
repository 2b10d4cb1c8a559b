"""Property tests: the compatibility functions, the mass matrix, the contact law
and the file parsers over random inputs, each against a property that holds by the physics or
the geometry rather than a number the code produced."""

from __future__ import annotations

import copy
import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from models.contact import EDGE_RADIUS, LAW, ContactLaw, Outputs, law_parameters
from models.errors import InputError
from models.lagrangian import INERTIAL, SYMBOLIC
from models.peg_hole import MisalignedPeg, chamfer_depth
from models.robot import DEFAULT_ROBOT, load_robot
from ocp.problem.compatibility import Structure, allowable_function
from ocp.problem.task import DEFAULT_TASK, load_task

# 50 examples in CI; PROPERTY_EXAMPLES=2000 for a deeper search by hand
FAST = settings(max_examples=int(os.environ.get("PROPERTY_EXAMPLES", "50")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

signs = st.sampled_from([1.0, -1.0])


@st.composite
def cases(draw):
    """A case's parameters (tan α, b, dx, dy, dθ, sx, sy, sθ) with at least one misalignment,
    and its structure (the faces met are those misaligned)."""
    tan_a = np.tan(np.radians(draw(st.floats(10.0, 80.0))))
    b = draw(st.floats(0.005, 0.05))
    mis = [draw(st.sampled_from([0.0]) | st.floats(1e-6, 2e-4)) for _ in range(2)]
    dth = draw(st.sampled_from([0.0]) | st.floats(1e-5, 2e-2))
    assume(max(mis) > 0.0 or dth > 0.0)
    p = np.array([tan_a, b, mis[0], mis[1], dth, draw(signs), draw(signs), draw(signs)])
    return p, Structure(face_x=mis[0] > 0.0, face_y=mis[1] > 0.0, rotation=dth > 0.0)


def g_of(p: np.ndarray, structure: Structure, delta: np.ndarray) -> float:
    return float(allowable_function(structure)(delta, p))


def deflection(draw, p: np.ndarray) -> np.ndarray:
    """A deflection from well before to past alignment: s_j Δ_j in [-d_j, 2 d_j] (mrad-scale
    in θz if the case is not rotated, to see that it does not matter)."""
    scale = np.array([p[2], p[3], p[4]])
    scale = np.where(scale > 0.0, scale, [5e-5, 5e-5, 1e-3])
    frac = np.array([draw(st.floats(-1.0, 2.0)) for _ in range(3)])
    return p[5:8] * frac * scale


@FAST
@given(data=st.data(), case=cases(), j=st.integers(0, 2), step=st.floats(0.0, 1.0))
def test_allowable_insertion_is_monotone_in_each_deflection(data, case, j, step):
    """Deflecting further toward alignment (along s_j) never lowers g: every branch grows with
    s_j Δ_j (Eq. 1 linearly, Eq. 2's lift-up because cos + sin grows on (-π/4, π/4))."""
    p, structure = case
    delta = deflection(data.draw, p)
    further = delta.copy()
    further[j] += p[5 + j] * step * max(p[2 + j], 1e-4)
    assert g_of(p, structure, further) >= g_of(p, structure, delta) - 1e-15


@FAST
@given(data=st.data(), case=cases())
def test_depth_reached_exactly_at_alignment_and_never_passed(data, case):
    """At Δ = s ⊙ d (every misalignment taken up) g is the depth h = D tan α + z_r(dθ); at no
    deflection does it exceed h; at Δ = 0 it is 0 (first contact)."""
    p, structure = case
    tan_a, b, dx, dy, dth = p[:5]
    h = max(dx, dy) * tan_a + 0.5 * b * tan_a * (1.0 - 1.0 / (np.cos(dth) + np.sin(dth)))
    assert float(chamfer_depth(tan_a, b, dx, dy, dth)) == np.float64(h) or np.isclose(
        float(chamfer_depth(tan_a, b, dx, dy, dth)), h, rtol=1e-14, atol=0)
    aligned = p[5:8] * p[2:5]
    assert np.isclose(g_of(p, structure, aligned), h, rtol=1e-12, atol=1e-18)
    assert g_of(p, structure, deflection(data.draw, p)) <= h * (1 + 1e-12) + 1e-18
    assert abs(g_of(p, structure, np.zeros(3))) <= 1e-12 * h + 1e-18


@FAST
@given(data=st.data(), case=cases(), j=st.integers(0, 2))
def test_allowable_insertion_is_symmetric_under_sign_mirroring(data, case, j):
    """Mirroring a direction (s_j → −s_j, Δ_j → −Δ_j) is the same part seen in a mirror: g
    does not change."""
    p, structure = case
    delta = deflection(data.draw, p)
    mirrored_p, mirrored_delta = p.copy(), delta.copy()
    mirrored_p[5 + j] *= -1.0
    mirrored_delta[j] *= -1.0
    assert g_of(mirrored_p, structure, mirrored_delta) == g_of(p, structure, delta)


@st.composite
def inertial_parameters(draw):
    """A SCARA of this shape: positive masses, lengths and link inertias, the centres of
    mass anywhere along their links."""
    m = [draw(st.floats(0.05, 50.0)) for _ in range(3)]
    a1, a2 = draw(st.floats(0.05, 1.5)), draw(st.floats(0.05, 1.5))
    a1s, a2s = draw(st.floats(0.0, 1.0)) * a1, draw(st.floats(0.0, 1.0)) * a2
    inertia = [draw(st.floats(1e-5, 2.0)) for _ in range(3)]
    values = dict(zip(("m1", "m2", "m3"), m)) | {"a1": a1, "a2": a2, "a1_star": a1s,
                                                  "a2_star": a2s} | dict(zip(("I1", "I2", "I3"),
                                                                             inertia))
    return np.array([values[name] for name in INERTIAL])


@FAST
@given(P=inertial_parameters(), theta=st.lists(st.floats(-np.pi, np.pi), min_size=3,
                                                 max_size=3))
def test_mass_matrix_symmetric_positive_definite(P, theta):
    """M(θ) is symmetric, and M − Q is positive semi-definite, where Q is the link inertias'
    own part I1 ω1² + I2 (ω1+ω2)² + I3 (ω1+ω2+ω3)² of 2T (the masses' part is a sum of
    m |v|² ≥ 0): so λ_min(M) ≥ λ_min(Q) > 0 at every angle, stretched arm included. And M
    depends on θ2 alone, as A + B cos θ2 (the form models.scara's NLP parameters take)."""
    M = np.array(SYMBOLIC["mass_matrix"](theta, P))
    assert np.array_equal(M, M.T)
    I1, I2, I3 = P[7:10]
    e = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    Q = I1 * np.outer(e[0], e[0]) + I2 * np.outer(e[1], e[1]) + I3 * np.outer(e[2], e[2])
    scale = np.abs(M).max()
    assert np.linalg.eigvalsh(M - Q).min() >= -1e-12 * scale
    assert np.linalg.eigvalsh(M).min() >= np.linalg.eigvalsh(Q).min() * (1 - 1e-9) > 0.0
    A = np.array(SYMBOLIC["mass_matrix"]([0.0, np.pi / 2, 0.0], P))
    B = np.array(SYMBOLIC["mass_matrix"]([0.0, 0.0, 0.0], P)) - A
    np.testing.assert_allclose(M, A + B * np.cos(theta[1]), rtol=0, atol=1e-12 * scale)


@st.composite
def pegs(draw):
    """A misaligned peg (the misalignment ≥ 0, any signs) over a hole with clearance."""
    b = draw(st.floats(0.005, 0.05))
    mis = np.array([draw(st.floats(0.0, 2e-4)), draw(st.floats(0.0, 2e-4)),
                    draw(st.floats(0.0, 1e-2))])
    s = np.array([draw(signs), draw(signs), draw(signs)])
    return MisalignedPeg("p", mis, s, np.array([25.0, 25.0, 0.5]),
                         float(np.tan(np.radians(draw(st.floats(15.0, 75.0))))), b,
                         draw(st.floats(0.0, 2e-5)))


def loads_at(peg, law, delta, rate, z, zdot) -> np.ndarray:
    return np.array(LAW["loads"](delta, rate, [z, zdot], law_parameters(peg, law))).ravel()


laws = st.builds(ContactLaw, stiffness=st.floats(1e5, 1e9), damping=st.floats(0.0, 1.0),
                 friction=st.floats(0.0, 0.5))
small = st.floats(-1e-3, 1e-3)


@FAST
@given(peg=pegs(), law=laws, z=st.floats(-15.0, -2.0).map(lambda e: -(10.0 ** e)), zdot=small,
       rate=st.lists(small, min_size=3, max_size=3))
def test_no_load_above_first_contact(peg, law, z, zdot, rate):
    """Undeflected and above first contact (z < 0), no corner reaches the chamfer (its
    penetration is z + (d_j − D) tan α − z_r(dθ) ± z_r(dθ) ≤ z < 0, by the geometry): no
    load on the hand, no reaction, no normal force, whatever the speeds."""
    out = loads_at(peg, law, np.zeros(3), rate, z, zdot)
    assert np.all(out[Outputs.penetration] < 0.0)
    assert np.all(np.abs(out[Outputs.w]) <= 1e-20)
    assert abs(out[Outputs.reaction]) <= 1e-20
    assert np.all(np.abs(out[Outputs.normal]) <= 1e-20)


@FAST
@given(peg=pegs(), law=laws, j=st.sampled_from([0, 1]), frac=st.floats(-0.5, 1.5),
       delta=st.lists(st.floats(-3e-4, 3e-4), min_size=3, max_size=3),
       rate=st.lists(small, min_size=3, max_size=3), zdot=st.floats(0.0, 0.1))
def test_the_far_side_pushes_as_the_near_side_at_the_same_overhang(peg, law, j, frac, delta,
                                                                   rate, zdot):
    """Mirror the hand's deflection in direction j about the misalignment (Δ_j → 2 d_j/s_j −
    Δ_j, its rate with it): the residual offset e_j changes sign, so the far side (j, −)
    reaches past its edge as far as the near side (j, +) did, and takes the same normal
    force, on the face or the wall (z anywhere from above the chamfer to below its edge);
    its lateral force on the peg is the same, toward the centre from the other side."""
    peg = dataclasses.replace(peg, clearance=min(peg.clearance, 0.5 * peg.misalignment[j]))
    delta, rate = np.array(delta), np.array(rate)
    mirrored, mirrored_rate = delta.copy(), rate.copy()
    mirrored[j] = 2.0 * peg.misalignment[j] / peg.signs[j] - delta[j]
    mirrored_rate[j] = -rate[j]
    z = frac * peg.chamfer_end
    near = loads_at(peg, law, delta, rate, z, zdot)
    far = loads_at(peg, law, mirrored, mirrored_rate, z, zdot)
    plus, minus = 2 * j, 2 * j + 1            # SIDES: x+, x-, y+, y-
    scale = max(abs(near[Outputs.normal][plus]), 1e-9)
    assert far[Outputs.normal][minus] == pytest.approx(near[Outputs.normal][plus], rel=1e-9,
                                                        abs=1e-12 * scale)
    assert far[Outputs.lateral][minus] == pytest.approx(near[Outputs.lateral][plus], rel=1e-9,
                                                         abs=1e-12 * scale)
    assert far[Outputs.overhang][minus] == pytest.approx(near[Outputs.overhang][plus],
                                                          rel=1e-12, abs=1e-18)


@FAST
@given(peg=pegs(), law=laws, z=st.floats(-12.0, -6.0).map(lambda e: 10.0 ** e))
def test_the_load_starts_at_first_contact(peg, law, z):
    """Undeflected, just past first contact (0 < z), the corner of the most misaligned side
    has penetrated by z: the chamfer pushes back (the converse of the test above)."""
    peg = dataclasses.replace(peg, clearance=0.0)     # first contact at z = 0 exactly
    assume(peg.misalignment.max() > 0.0)
    assume(z < peg.chamfer_end - EDGE_RADIUS)
    out = loads_at(peg, law, np.zeros(3), np.zeros(3), z, 0.0)
    assert out[Outputs.reaction] > 0.0
    np.testing.assert_allclose(out[Outputs.penetration].max(), z, rtol=1e-6)


@FAST
@given(peg=pegs(), law=laws, z=st.floats(-1e-3, 1e-3), zdot=small,
       delta=st.lists(st.floats(-3e-4, 3e-4), min_size=2, max_size=2), dth=st.floats(-1e-2, 1e-2))
def test_no_load_where_nothing_penetrates(peg, law, z, zdot, delta, dth):
    """Wherever the law finds every side's penetration negative, it puts no load anywhere:
    the load comes from penetration only."""
    out = loads_at(peg, law, np.array([*delta, dth]), np.zeros(3), z, zdot)
    assume(np.all(out[Outputs.penetration] < -1e-12))
    assert np.all(np.abs(out[Outputs.w]) <= 1e-12)
    assert np.all(np.abs(out[Outputs.normal]) <= 1e-12)


@FAST
@given(peg=pegs(), law=laws, frac=st.floats(0.05, 0.9), zdot=st.floats(0.0, 0.1))
def test_without_friction_the_face_pushes_along_its_normal(peg, law, frac, zdot):
    """μ = 0, on the chamfer face (0 < z < h_c, above the edge's rounding): each side's
    force on the peg is normal to a face inclined at α, lateral = tan α × vertical."""
    law = ContactLaw(law.stiffness, law.damping, 0.0)
    face = peg.chamfer_end - EDGE_RADIUS
    assume(face > 1e-7)
    out = loads_at(peg, law, np.zeros(3), np.zeros(3), frac * face, zdot)
    lateral, vertical = out[Outputs.lateral], out[Outputs.vertical]
    np.testing.assert_allclose(lateral, peg.tan_alpha * vertical, rtol=1e-9,
                               atol=1e-12 * max(1.0, np.abs(vertical).max()))


# YAML values of every kind a file may hold, nested a little
TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=6)
SCALARS = (st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats() | TEXT)
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=3)
                      | st.dictionaries(TEXT | st.integers(-3, 3), inner, max_size=3),
                      max_leaves=8)


def paths(data, prefix=()):
    """Every key path of a nested mapping (and into lists of numbers: theta0's entries)."""
    out = []
    for key, value in data.items():
        out.append((*prefix, key))
        if isinstance(value, dict):
            out += paths(value, (*prefix, key))
        elif isinstance(value, list):
            out += [(*prefix, key, i) for i in range(len(value))]
    return out


DEFAULT_TASK_DATA = yaml.safe_load(DEFAULT_TASK.read_text())
DEFAULT_ROBOT_DATA = yaml.safe_load(DEFAULT_ROBOT.read_text())


def mutated(base: dict, path: tuple, value) -> dict:
    data = copy.deepcopy(base)
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return data


def parses_or_refuses(loader, data) -> None:
    """Writing `data` as YAML and reading it gives the loader's result or one InputError on
    one line, naming a field (`task.`, `robot.`) or the file; never another exception."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "file.yaml"
        path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
        try:
            loader(path)
        except InputError as exc:
            message = str(exc)
            assert "\n" not in message and message.strip(), repr(message)
            assert message.startswith(("task", "robot")), message


@FAST
@given(path=st.sampled_from(paths(DEFAULT_TASK_DATA)), value=VALUES)
def test_task_parser_refuses_in_one_line(path, value):
    parses_or_refuses(load_task, mutated(DEFAULT_TASK_DATA, path, value))


@FAST
@given(data=st.dictionaries(TEXT | st.sampled_from(list(DEFAULT_TASK_DATA)), VALUES,
                            max_size=4))
def test_any_task_mapping_gives_a_task_or_one_line(data):
    parses_or_refuses(load_task, data)


@FAST
@given(path=st.sampled_from(paths(DEFAULT_ROBOT_DATA)), value=VALUES)
def test_robot_parser_refuses_in_one_line(path, value):
    parses_or_refuses(load_robot, mutated(DEFAULT_ROBOT_DATA, path, value))


def test_the_parsers_accept_their_defaults():
    """The premise of the three tests above: unchanged, both files load."""
    assert load_task(DEFAULT_TASK).chamfer == np.radians(45.0)
    assert load_robot(DEFAULT_ROBOT).theta0[1] == np.radians(116.45)
