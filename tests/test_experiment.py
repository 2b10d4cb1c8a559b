"""The strategies of Section 4 and `python -m studies.experiment`."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest
import yaml
from conftest import ROOT
from scipy.integrate import solve_ivp

from models.errors import InputError
from ocp.contact_plan.moves import arrive_at_speed_time, rest_to_rest_time


def travelled(switches: list[tuple[float, float]], T: float) -> tuple[float, float]:
    """Distance and final speed of a double integrator under piecewise-constant acceleration
    [(from time, acceleration), ...], integrated numerically."""
    def accel(t: float) -> float:
        return [a for t0, a in switches if t >= t0][-1]
    sol = solve_ivp(lambda t, x: [x[1], accel(t)], (0.0, T), [0.0, 0.0], rtol=1e-12,
                    atol=1e-15, max_step=T / 2000)
    return sol.y[0, -1], sol.y[1, -1]


@pytest.mark.parametrize("distance", [0.025, 0.005])   # trapezoidal, then triangular
def test_rest_to_rest_time_covers_the_distance(distance):
    v, a = 0.5, 10.0
    T = rest_to_rest_time(distance, v, a)
    t_acc = min(v / a, T / 2)
    d, v_end = travelled([(0.0, a), (t_acc, 0.0), (T - t_acc, -a)], T)
    assert d == pytest.approx(distance, rel=1e-6)
    assert abs(v_end) < 1e-9
    assert (T > 2 * v / a) == (distance > v**2 / a)


def test_arrive_at_speed_time():
    v, a, distance = 0.025, 10.0, 0.025
    T = arrive_at_speed_time(distance, v, a)
    d, v_end = travelled([(0.0, a), (v / a, 0.0)], T)
    assert d == pytest.approx(distance, rel=1e-6) and v_end == pytest.approx(v)
    with pytest.raises(InputError, match="task.approach.height_m"):
        arrive_at_speed_time(1e-6, v, a)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studies.experiment", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_experiment_cli(tmp_path):
    out = tmp_path / "exp"
    p = run_cli("--out", str(out))
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in out.iterdir()) == [
        "experiment.csv", "fig14_contact_force_z.png", "fig15_moment_z.png", "fig16_force_y.png",
        "summary.yaml"]
    s = yaml.safe_load((out / "summary.yaml").read_text())
    assert [c["claim"][:2] for c in s["claims"]] == ["6a", "6b", "6c", "6d", "7 "]
    slow, fast = s["strategies"].values()
    # cycle = approach + insertion (through the chamfer, then down the hole); the paper's
    # strategy approaches at full speed
    for st in (slow, fast):
        assert st["cycle_s"] == pytest.approx(st["approach_s"] + st["insertion_s"])
        assert st["insertion_s"] > st["planned_crossing_s"]
    assert fast["approach_s"] < slow["approach_s"]
    # the planned crossing at constant speed is the chamfer's end / v
    assert slow["planned_crossing_s"] == pytest.approx(s["chamfer_end_m"]
                                                       / slow["contact_speed_m_s"])
    assert "claim" in p.stdout and "verdict" in p.stdout
    # the claims' verdicts as MODEL.md §13 states them
    verdicts = {c["claim"].split()[0]: c["verdict"] for c in s["claims"]}
    assert verdicts == {"6a": "holds", "6b": "holds", "6c": "does not hold", "6d": "partly",
                        "7": "partly"}
    # and what they rest on, from the cases' first-contact peaks: the allowable vertical
    # reaction is the paper's 25 N (N_max cos 45° with N_max = 25 N / sin 45°)
    first = {name: {c: v["first_contact_peak"] for c, v in st["cases"].items()}
             for name, st in (("slow", slow), ("fast", fast))}
    pressed = [c for c, v in first["slow"].items() if v["Fz_N"] > 0.0]
    assert len(pressed) == 7                           # case e fits the hole untouched

    def cut(c: str, k: str) -> float:
        return 1.0 - abs(first["fast"][c][k]) / abs(first["slow"][c][k])

    assert all(first["slow"][c]["Fz_N"] > 5.0 * 25.0 for c in pressed)       # 6a: 5.3-13.8x
    assert all(0.6 < cut(c, "Fz_N") < 0.9 for c in pressed)                  # 6b: 69-81 %
    assert abs(cut("h", "tau_z_Nm")) < 0.1                                   # 6c: -2 %, not 50 %
    # on the y face alone (case b, both strategies) Fy = Fz tan 45° = Fz: cut alike, which
    # is not "less marked" (before, roundoff decided it)
    alone = [c for c in pressed if all(abs(v[c]["Fy_N"] - v[c]["Fz_N"]) <= 1e-9 * v[c]["Fz_N"]
                                       for v in first.values())]
    assert alone == ["b"]
    assert abs(cut("b", "Fy_N") - cut("b", "Fz_N")) < 1e-9
    less = [c for c in pressed if cut(c, "Fy_N") < cut(c, "Fz_N") - 1e-6]
    assert sorted(less) == ["a", "c", "d", "f", "g", "h"]                    # 6d: 6 of 7
    assert slow["cycle_s"] == pytest.approx(1.045, abs=2e-3)                 # 7: 1.045 s
    assert fast["cycle_s"] == pytest.approx(0.139, abs=2e-3)                 #    -> 0.139 s
    with (out / "experiment.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["case"] for r in rows} == set(slow["cases"])


@pytest.mark.parametrize("args, field", [(("--case", "z"), "--case"), (("--slow", "0"), "--slow")])
def test_experiment_bad_input(tmp_path, args, field):
    out = tmp_path / "exp"
    p = run_cli(*args, "--out", str(out))
    assert p.returncode == 2 and field in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()
