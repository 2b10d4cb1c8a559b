"""Bad input: a one-line error naming the field and the value, exit 2; an infeasible task,
exit 3 naming the case; nothing written to --out in either case (SPEC §6)."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import studies.cases
from models.robot import DEFAULT_ROBOT, load_robot
from studies._cli import run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot_data():
    return yaml.safe_load(DEFAULT_ROBOT.read_text())


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_cases(argv, capsys):
    rc = run(studies.cases.main, [str(a) for a in argv])
    captured = capsys.readouterr()
    return rc, captured.err


def assert_one_line(err: str, prefix: str) -> str:
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert lines[0].startswith(prefix), err
    return lines[0]


def _missing(d):
    del d["links"]["m2"]


def _unknown(d):
    d["links"]["m4"] = {"value": 1.0, "unit": "kg", "source": "test"}


def _string_mass(d):
    d["links"]["m1"]["value"] = "heavy"


def _zero_mass(d):
    d["links"]["m1"]["value"] = 0.0


def _negative_mass(d):
    d["links"]["m3"]["value"] = -1.34


def _zero_length(d):
    d["links"]["a2"]["value"] = 0.0


def _zero_stiffness(d):
    d["joints"]["k"]["value"] = [36722.0, 0.0, 4500.0]


def _negative_stiffness(d):
    d["joints"]["k"]["value"] = [36722.0, 8878.0, -4500.0]


def _zero_i3(d):
    d["links"]["I3"]["value"] = 0.0


def _stretched(d):
    d["configuration"]["theta0"]["value"] = [45.0, 0.0, -7.56]


def _folded(d):
    d["configuration"]["theta0"]["value"] = [45.0, 180.0, -7.56]


def _bad_unit(d):
    d["links"]["a1"]["unit"] = "furlong"


BAD_ROBOTS = {
    # name: (modify, substrings the message must hold: the field and the value)
    "missing field": (_missing, ["robot.links.m2", "missing"]),
    "unknown field": (_unknown, ["robot.links.m4", "unknown"]),
    "string mass": (_string_mass, ["robot.links.m1", "heavy"]),
    "zero mass": (_zero_mass, ["robot.links.m1", "positive", "0"]),
    "negative mass": (_negative_mass, ["robot.links.m3", "-1.34"]),
    "zero length": (_zero_length, ["robot.links.a2", "positive", "0"]),
    "zero stiffness": (_zero_stiffness, ["robot.joints.k[1]", "positive", "0"]),
    "negative stiffness": (_negative_stiffness, ["robot.joints.k[2]", "-4500"]),
    "I3 = 0": (_zero_i3, ["robot.links.I3", "positive definite", "0"]),
    "theta2 = 0 deg": (_stretched, ["robot.configuration.theta0[1]", "0 deg", "singular"]),
    "theta2 = 180 deg": (_folded, ["robot.configuration.theta0[1]", "180", "singular"]),
    "unknown unit": (_bad_unit, ["robot.links.a1.unit", "furlong"]),
    "negative gripper": (lambda d: d["gripper"]["lateral_compliance"].update(value=-1e-6),
                         ["robot.gripper.lateral_compliance", "negative", "-1e-06"]),
}


@pytest.mark.parametrize("case", list(BAD_ROBOTS))
def test_bad_robot_file(tmp_path, capsys, robot_data, case):
    modify, expected = BAD_ROBOTS[case]
    data = copy.deepcopy(robot_data)
    modify(data)
    path = write_yaml(tmp_path / "robot.yaml", data)
    out = tmp_path / "out"
    rc, err = run_cases(["--robot", path, "--out", out], capsys)
    assert rc == 2
    line = assert_one_line(err, "error:")
    for text in expected:
        assert text in line, line
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.yaml"]   # no scratch left


def test_robot_units_are_converted(tmp_path, robot_data):
    """The same robot written in mm, g, kg mm², rad loads to the same SI numbers."""
    d = copy.deepcopy(robot_data)
    links = d["links"]
    links["a2"].update(value=250.0, unit="mm")
    links["a2_star"].update(value=84.0, unit="mm")
    links["m3"].update(value=1340.0, unit="g")
    links["I3"].update(value=227.0, unit="kg mm^2")
    theta0 = [float(v) for v in np.radians([45.0, 116.45, -7.56])]
    d["configuration"]["theta0"].update(value=theta0, unit="rad")
    r = load_robot(write_yaml(tmp_path / "r.yaml", d))
    ref = load_robot()
    for name in ("a2", "a2_star", "m3", "I3"):
        assert getattr(r, name) == pytest.approx(getattr(ref, name), rel=1e-14)
    np.testing.assert_allclose(r.theta0, ref.theta0, rtol=1e-14)
    assert ref.a2 == 0.25 and ref.m3 == 1.34 and ref.I3 == 2.27e-4


BAD_TASKS = {
    "wedging chamfer": ({"loads": {"mu": 1.2}}, [], ["task.loads.mu", "1.2", "wedge"]),
    "wedging at 30 deg": ({"loads": {"mu": 0.6}}, ["--chamfer", "30"], ["task.loads.mu", "0.6"]),
    "chamfer 90": ({"chamfer_deg": 90.0}, [], ["task.chamfer_deg", "90"]),
    "unknown field": ({"peg_length_m": 0.1}, [], ["task.peg_length_m", "unknown"]),
    "negative d": ({"misalignment": {"d_m": -1e-5}}, [], ["task.misalignment.d_m", "-1e-05"]),
    "string mu": ({"loads": {"mu": "low"}}, [], ["task.loads.mu", "low"]),
}


@pytest.mark.parametrize("case", list(BAD_TASKS))
def test_bad_task_file(tmp_path, capsys, case):
    data, extra, expected = BAD_TASKS[case]
    path = write_yaml(tmp_path / "task.yaml", data)
    out = tmp_path / "out"
    rc, err = run_cases(["--task", path, "--out", out, *extra], capsys)
    assert rc == 2
    line = assert_one_line(err, "error:")
    for text in expected:
        assert text in line, line
    assert not out.exists()


def test_mu_below_tan_alpha_is_accepted():
    """The wedging test is tan α ≤ μ: μ = 0.6 is fine at 45° (tan = 1), refused at 30°."""
    from ocp.problem.task import load_task
    t = load_task(**{"loads.mu": 0.6})
    assert t.allowable_lateral()[0] == pytest.approx(
        t.normal_max * (np.sin(np.pi / 4) - 0.6 * np.cos(np.pi / 4)), rel=1e-14)


def test_misalignment_larger_than_loads_can_deflect(tmp_path, capsys, model):
    """d = 10 mm: the static deflection under 25 N is ~0.1 mm, so the translational cases
    never cross: exit 3, naming them."""
    static = np.abs(model.static_deflection([25.0, 25.0, 0.0])[:2]).max()
    assert static < 0.01 / 10                     # the premise, from J0 K⁻¹ J0ᵀ w
    path = write_yaml(tmp_path / "task.yaml", {"misalignment": {"d_m": 0.01}})
    out = tmp_path / "out"
    rc, err = run_cases(["--task", path, "--out", out, "--quiet", "--dt-us", "100"], capsys)
    assert rc == 3
    line = assert_one_line(err, "infeasible:")
    assert "case a" in line and "case b" in line and "10 mm" in line
    assert "case e" not in line                   # the rotation-only case does cross
    assert not out.exists()


def test_cli_subprocess_bad_task(tmp_path):
    path = write_yaml(tmp_path / "bad.yaml", {"loads": {"mu": 1.2}})
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-m", "studies.cases", "--task", str(path),
                           "--out", str(out)], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith("error:") and "mu" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_infeasible_message_gives_true_reason(tmp_path, capsys, model):
    """Regression (ocp/profiles.py, _never_crosses): with `signs: all` several sign patterns of case h
    never cross (SPEC §3: the lateral loads turn the hand against the rotational correction),
    although each direction on its own does deflect past its misalignment. No direction is
    "short", so the message falls back to the first misaligned direction and states that the
    misalignment is larger than the largest deflection, quoting a deflection that is larger
    (e.g. "dx = 0.05 mm is larger than the largest deflection 0.1494 mm"). The reason given
    must at least be true; here the true reason is that the faces and the corner are never
    cleared at the same time."""
    import re

    from scipy.integrate import solve_ivp

    from ocp.problem.cases import build_cases
    from ocp.problem.task import load_task

    task = {"cases": {"h": {"label": "dx = dy and dθz", "dx": 1, "dy": 1, "dtheta": 1}},
            "signs": "all"}
    path = write_yaml(tmp_path / "task.yaml", task)
    out = tmp_path / "out"
    rc, err = run_cases(["--task", path, "--out", out, "--quiet", "--dt-us", "100"], capsys)
    assert rc == 3
    line = assert_one_line(err, "infeasible:")
    assert not out.exists()
    named = re.findall(r"case (h[+-]+):", line)
    assert named, line
    # an independent integration: every direction of the first named pattern does reach its
    # misalignment within 20 ms, so "larger than the largest deflection" cannot be the reason
    case = {c.name: c for c in build_cases(load_task(path))}[named[0]]
    w = case.load_step
    sol = solve_ivp(lambda _t, x: np.array(model.ode(x, w)).ravel(), (0.0, 0.02), np.zeros(6),
                    method="DOP853", rtol=1e-10, atol=1e-20, t_eval=np.linspace(0, 0.02, 2001))
    reach = ((model.J0 @ sol.y[:3]).T * case.signs).max(axis=0)
    assert np.all(reach > case.misalignment)
    # every "misalignment ... = a mm is larger than the largest deflection b mm" must hold
    claims = re.findall(r"= ([0-9.e+-]+) m(?:m|rad) is larger than the largest deflection "
                        r"([0-9.e+-]+) m(?:m|rad)", line)
    never_together = line.count("never all at once")
    assert len(claims) + never_together == len(named)
    assert never_together >= 1
    false = [(a, b) for a, b in claims if not float(a) > float(b)]
    assert not false, f"the message states false reasons: {false}"


def test_gripper_compliance_units(tmp_path, robot_data):
    d = copy.deepcopy(robot_data)
    d["gripper"]["lateral_compliance"].update(value=0.8, unit="um/N")
    d["gripper"]["lateral_compliance"].pop("range", None)   # the default's range is in m/N
    assert load_robot(write_yaml(tmp_path / "r.yaml", d)).gripper_compliance == pytest.approx(8e-7)
    del d["gripper"]                       # optional: a rigid gripper
    assert load_robot(write_yaml(tmp_path / "r2.yaml", d)).gripper_compliance == 0.0
