"""The bad-input catalogue: every command and both files, each entry refused up
front with exit 2 (or 3) and one line on stderr naming the field and the value, nothing left
in --out; and an interrupted command leaves no output directory."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import studies.cases
import studies.contact_stiffness
import studies.cycle
import studies.experiment
import studies.min_time
import studies.placement
import studies.responses
import studies.sweep
from models.robot import DEFAULT_ROBOT
from studies._cli import run

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {"min_time": studies.min_time, "cycle": studies.cycle, "sweep": studies.sweep,
            "experiment": studies.experiment, "responses": studies.responses,
            "cases": studies.cases, "contact_stiffness": studies.contact_stiffness,
            "placement": studies.placement}
ROBOT = yaml.safe_load(DEFAULT_ROBOT.read_text())


def robot(change):
    """A robot file: the default one with `change(data)` applied."""
    def write(tmp: Path) -> Path:
        data = copy.deepcopy(ROBOT)
        change(data)
        path = tmp / "robot.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path
    return ("--robot", write)


def task(data):
    """A task file of these fields over the defaults."""
    def write(tmp: Path) -> Path:
        path = tmp / "task.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path
    return ("--task", write)


def sweep_file(data):
    def write(tmp: Path) -> Path:
        path = tmp / "sweep.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False) if not isinstance(data, str)
                        else data)
        return path
    return ("--file", write)


def link(name, **entry):
    return lambda d: d["links"][name].update(entry)


def setting(section, name, **entry):
    return lambda d: d[section][name].update(entry)


def theta0(*deg):
    return lambda d: d["configuration"]["theta0"].update(value=list(deg), unit="deg")


# name: (command, argv ({out} and {file} filled in), file or None, exit, substrings of the line).
# {file} is an existing regular file; {out} the --out that must stay untouched.
FILE_OUT, UNDER_FILE = "{file}", "{file}/sub/out"
CATALOGUE = {
    # --out unusable, checked before any work, in every command that writes
    "min_time --out is a file": ("min_time", ["--out", FILE_OUT], None, 2, ["--out", "exists"]),
    "cycle --out under a file": ("cycle", ["--out", UNDER_FILE], None, 2,
                                 ["--out", "cannot be created", "is a file"]),
    "sweep --out is a file": ("sweep", ["--param", "mu=0,0.1", "--out", FILE_OUT], None, 2,
                              ["--out", "exists"]),
    "experiment --out under a file": ("experiment", ["--out", UNDER_FILE], None, 2,
                                      ["--out", "cannot be created"]),
    "responses --out is a file": ("responses", ["--out", FILE_OUT], None, 2, ["--out", "exists"]),
    "cases --out under a file": ("cases", ["--out", UNDER_FILE], None, 2,
                                 ["--out", "cannot be created"]),
    "contact_stiffness --out is a file": ("contact_stiffness", ["--out", FILE_OUT], None, 2,
                                          ["--out", "exists"]),
    "placement --out under a file": ("placement", ["--out", UNDER_FILE], None, 2,
                                     ["--out", "cannot be created"]),
    # sizes beyond a stated limit, refused with the limit named
    "min_time -N 1e8": ("min_time", ["-N", "100000000"], None, 2, ["-N", "100000000", "1000]"]),
    "min_time -N 2": ("min_time", ["-N", "2"], None, 2, ["-N", "got 2", "[5,"]),
    "min_time --nominal --cases-only": ("min_time", ["--nominal", "--cases-only"], None, 2,
                                        ["--nominal", "--cases-only"]),
    "min_time --dt-us 0.001": ("min_time", ["--dt-us", "0.001"], None, 2,
                               ["--dt-us", "0.001", "[1, 1000]"]),
    "cycle --dt-us 1e9": ("cycle", ["--dt-us", "1e9"], None, 2, ["--dt-us", "1e+09", "1000]"]),
    "min_time --servo-hz 1e9": ("min_time", ["--servo-hz", "1e9"], None, 2,
                                ["--servo-hz", "1e+09", "100000]"]),
    "sweep -N 5000": ("sweep", ["--param", "mu=0,0.1", "-N", "5000"], None, 2,
                      ["-N", "5000", "1000]"]),
    "sweep a billion values": ("sweep", ["--param", "chamfer_deg=30:60:1000000000"], None, 2,
                               ["--param chamfer_deg", "1000000000", "100000"]),
    "sweep a million points": ("sweep", ["--param", "chamfer_deg=30:60:1000",
                                         "--param", "mu=0:0.3:1000"], None, 2,
                               ["--param", "1000000 points", "100000"]),
    "responses 10^9 samples": ("responses", ["--duration-ms", "1e6", "--dt-us", "1"], None, 2,
                               ["--duration-ms", "1e+06", "1000000 samples"]),
    "contact_stiffness --points 1e5": ("contact_stiffness", ["--points", "100000"], None, 2,
                                       ["--points", "100000", "100]"]),
    "placement --grid 100,100,100": ("placement", ["--grid", "100,100,100"], None, 2,
                                     ["--grid", "1000000 places", "100000"]),
    "placement --grid 2^63,2,1": ("placement", ["--grid", "9223372036854775807,2,1"], None, 2,
                                  ["--grid", "18446744073709551614 places"]),
    "placement --evals 1e9": ("placement", ["--evals", "1000000000"], None, 2,
                              ["--evals", "1000000000", "100000]"]),
    # NaN and infinity
    "responses --Fx nan": ("responses", ["--Fx", "nan"], None, 2, ["--Fx", "nan"]),
    "responses --tau inf": ("responses", ["--tau", "inf"], None, 2, ["--tau", "inf"]),
    "cases --chamfer nan": ("cases", ["--chamfer", "nan"], None, 2, ["task.chamfer_deg", "nan"]),
    "contact_stiffness --k-max inf": ("contact_stiffness", ["--k-max", "inf"], None, 2,
                                      ["--k-min/--k-max", "inf"]),
    "min_time --start-height nan": ("min_time", ["--start-height", "nan"], None, 2,
                                    ["--start-height", "nan"]),
    "cycle --start-height inf": ("cycle", ["--start-height", "inf"], None, 2,
                                 ["task.approach.height_m", "inf"]),
    "experiment --slow nan": ("experiment", ["--slow", "nan"], None, 2, ["--slow", "nan"]),
    "sweep --param mu=nan": ("sweep", ["--param", "mu=0,nan"], None, 2, ["--param mu", "nan"]),
    "sweep file .nan": ("sweep", [], sweep_file("params:\n  chamfer_deg: [30.0, .nan]\n"), 2,
                        ["sweep.params.chamfer_deg", "nan"]),
    "task normal_max_N .inf": ("cases", [], task({"loads": {"normal_max_N": float("inf")}}), 2,
                               ["task.loads.normal_max_N", "inf"]),
    "robot m2 .nan": ("cases", [], robot(link("m2", value=float("nan"))), 2,
                      ["robot.links.m2.value", "nan"]),
    # wrong types
    "task chamfer as text": ("min_time", [], task({"chamfer_deg": "forty-five"}), 2,
                             ["task.chamfer_deg", "forty-five"]),
    "task misalignment a number": ("cases", [], task({"misalignment": 5}), 2,
                                   ["task.misalignment", "5"]),
    "task z_axis_limits 'yes'": ("cases", [], task({"z_axis_limits": "yes"}), 2,
                                 ["task.z_axis_limits", "yes"]),
    "task elbow a list": ("placement", [], task({"workspace": {"elbow": [1]}}), 2,
                          ["task.workspace.elbow", "[1]"]),
    "robot k of two": ("cases", [], robot(setting("joints", "k", value=[1.0, 2.0])), 2,
                       ["robot.joints.k.value", "[1.0, 2.0]"]),
    "robot unit a list": ("responses", [], robot(setting("configuration", "theta0", unit=["deg"])),
                          2, ["robot.configuration.theta0.unit", "['deg']"]),
    "sweep params a list": ("sweep", [], sweep_file({"params": [1, 2]}), 2, ["sweep.params"]),
    "sweep values a mapping": ("sweep", [], sweep_file({"params": {"mu": {"a": 1}}}), 2,
                               ["sweep.params.mu", "{'a': 1}"]),
    "sweep file not YAML": ("sweep", [], sweep_file("params: [1, 2\n"), 2,
                            ["sweep", "not valid YAML", "line"]),
    # signs
    "task negative damping": ("experiment", [], task({"contact": {"damping_s_m": -0.2}}), 2,
                              ["task.contact.damping_s_m", "-0.2"]),
    "task negative clearance": ("cycle", [], task({"hole": {"clearance_m": -1e-5}}), 2,
                                ["task.hole.clearance_m", "-1e-05"]),
    "robot negative v_max": ("experiment", [], robot(setting("z_axis", "v_max", value=-0.5)), 2,
                             ["robot.z_axis.v_max", "-0.5"]),
    "robot damping ratio 1.5": ("cases", [], robot(setting("joints", "damping_ratio",
                                                           value=[0.0, 0.0, 1.5])), 2,
                                ["robot.joints.damping_ratio[2]", "1.5"]),
    "min_time --servo-hz -1000": ("min_time", ["--servo-hz", "-1000"], None, 2,
                                  ["--servo-hz", "-1000"]),
    "contact_stiffness --k-min -1": ("contact_stiffness", ["--k-min", "-1"], None, 2,
                                     ["--k-min", "-1"]),
    # values written in the wrong unit
    "robot a1 = 400 m": ("min_time", [], robot(link("a1", value=400.0)), 2,
                         ["robot.links.a1", "400 m", "limit of 10 m"]),
    "robot unit inch": ("cases", [], robot(link("a2", unit="inch")), 2,
                        ["robot.links.a2.unit", "inch"]),
    "task peg 20 m wide": ("cases", [], task({"peg_width_m": 20.0}), 2,
                           ["task.peg_width_m", "20 m", "limit of 1 m"]),
    "task approach 25 m": ("experiment", [], task({"approach": {"height_m": 25.0}}), 2,
                           ["task.approach.height_m", "25 m"]),
    "cycle --start-height 25": ("cycle", ["--start-height", "25"], None, 2,
                                ["task.approach.height_m", "25 m"]),
    "task insertion 5 m deep": ("cycle", [], task({"hole": {"insertion_depth_m": 5.0}}), 2,
                                ["task.hole.insertion_depth_m", "5 m"]),
    # singular or unreachable configurations
    "robot theta2 = 0.01 deg": ("cases", [], robot(theta0(45.0, 0.01, -7.56)), 2,
                                ["robot.configuration.theta0[1]", "0.01 deg", "singular"]),
    "robot theta2 = -180 deg": ("min_time", [], robot(theta0(45.0, -180.0, 0.0)), 2,
                                ["robot.configuration.theta0[1]", "-180 deg", "singular"]),
    "placement out of reach": ("placement", [], task({"workspace": {"x_m": [2.0, 3.0]}}), 2,
                               ["task.workspace", "[2.0, 3.0]", "reach"]),
    "workspace spans 400 deg": ("placement", [], task({"workspace": {"phi_deg": [0.0, 400.0]}}),
                                2, ["task.workspace.phi_deg", "400"]),
    # empty or degenerate case lists
    "task no cases": ("cases", [], task({"cases": {}}), 2, ["task.cases", "{}"]),
    "task case without misalignment": ("min_time", [], task({"cases": {"z": {"dx": 0, "dy": 0,
                                                                              "dtheta": 0}}}),
                                       2, ["task.cases.z", "no misalignment"]),
    "task case dx 'rho2'": ("cases", [], task({"cases": {"a": {"dx": "rho2", "dy": 0,
                                                               "dtheta": 0}}}),
                            2, ["task.cases.a.dx", "rho2"]),
    "task no misalignment": ("min_time", [], task({"misalignment": {"d_m": 0.0,
                                                                      "dtheta_rad": 0.0}}), 2,
                             ["task.misalignment", "both 0"]),
    # ranges of uncertain numbers
    "task range lo above hi": ("cases", [], task({"hole": {"clearance_m": {
        "value": 1e-5, "range": [2e-5, 5e-6], "source": "x"}}}), 2,
        ["task.hole.clearance_m.range", "[2e-05, 5e-06]", "must hold the value 1e-05"]),
    "task range without the value": ("cases", [], task({"contact": {"stiffness_N_m": {
        "value": 1e7, "range": [2e7, 3e7], "source": "x"}}}), 2,
        ["task.contact.stiffness_N_m.range", "must hold the value 1e+07"]),
    "task range end unphysical": ("cases", [], task({"hole": {"clearance_m": {
        "value": 1e-5, "range": [-1e-6, 2e-5], "source": "x"}}}), 2,
        ["task.hole.clearance_m.range", "low end -1e-06", "must not be negative"]),
    "task range without source": ("cases", [], task({"contact": {"damping_s_m": {
        "value": 0.2, "range": [0.1, 0.5], "source": ""}}}), 2,
        ["task.contact.damping_s_m.source"]),
    "task range on a requirement": ("cases", [], task({"loads": {"normal_max_N": {
        "value": 35.0, "range": [30.0, 40.0], "source": "x"}}}), 2,
        ["task.loads.normal_max_N", "may not carry a range"]),
    "robot range on theta0": ("cases", [], robot(lambda d: d["configuration"]["theta0"].update(
        range=[[44.0, 116.0, -8.0], [46.0, 117.0, -7.0]])), 2,
        ["robot.configuration.theta0", "may not carry a range"]),
    "robot range outside the value": ("cases", [], robot(
        lambda d: d["links"]["I2"].update(range=[0.07, 0.1])), 2,
        ["robot.links.I2.range", "[0.07, 0.1]", "must hold the value 0.06"]),
    "robot range end unphysical": ("cases", [], robot(
        lambda d: d["joints"]["k"].update(range=[[-1.0, 6000.0, 3000.0],
                                                  [40000.0, 10000.0, 5000.0]])), 2,
        ["robot.joints.k[0].range", "low end -1", "must be positive"]),
    "task rho 1.5": ("cycle", [], task({"misalignment": {"rho": 1.5}}), 2,
                     ["task.misalignment.rho", "1.5"]),
    "experiment --case q": ("experiment", ["--case", "q"], None, 2, ["--case", "'q'"]),
    "sweep file no params": ("sweep", [], sweep_file({"params": {}}), 2,
                             ["sweep.params", "no parameters"]),
    "sweep file no values": ("sweep", [], sweep_file({"params": {"mu": []}}), 2,
                             ["sweep.params.mu", "no values"]),
    "sweep --param mu=": ("sweep", ["--param", "mu="], None, 2, ["--param mu", "empty value"]),
    "sweep unknown parameter": ("sweep", ["--param", "colour=1"], None, 2,
                                ["--param colour", "unknown parameter"]),
    # files that are not there
    "cases --robot missing": ("cases", ["--robot", "{tmp}/nowhere.yaml"], None, 2,
                              ["robot", "nowhere.yaml", "does not exist"]),
    "sweep --task missing": ("sweep", ["--param", "mu=0", "--task", "{tmp}/nowhere.yaml"], None, 2,
                             ["task", "nowhere.yaml", "does not exist"]),
    "sweep --resume missing": ("sweep", ["--param", "mu=0", "--resume", "{tmp}/nowhere"], None, 2,
                               ["--resume", "nowhere", "not a directory"]),
    "robot file not text": ("cases", ["--robot", "{binary}"], None, 2,
                            ["robot", "blob.bin", "not a text file"]),
    # more sizes, units and numbers past what a float holds
    "sweep --workers 100000": ("sweep", ["--param", "mu=0", "--workers", "100000"], None, 2,
                               ["--workers", "100000", "256]"]),
    "task k_c 1e20": ("cases", [], task({"contact": {"stiffness_N_m": 1e20}}), 2,
                      ["task.contact.stiffness_N_m", "1e+20", "1e+10]"]),
    "contact_stiffness --k-max 1e20": ("contact_stiffness", ["--k-max", "1e20"], None, 2,
                                       ["--k-min/--k-max", "1e+20", "1e+10"]),
    "task chamfer 10^400": ("cases", [], task({"chamfer_deg": 10 ** 400}), 2,
                            ["task.chamfer_deg", "finite", "integer of about 401 digits"]),
    # well formed but infeasible: the translational cases never reach 10 mm (exit 3)
    "cases d = 10 mm": ("cases", ["--quiet", "--dt-us", "100"],
                        task({"misalignment": {"d_m": 0.01}}), 3, ["case a", "10 mm"]),
}


def test_the_catalogue_is_broad():
    commands = {entry[0] for entry in CATALOGUE.values()}
    assert len(CATALOGUE) >= 40 and commands == set(COMMANDS)
    files = {entry[2][0] for entry in CATALOGUE.values() if entry[2] is not None}
    assert files == {"--robot", "--task", "--file"}


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_bad_input(name, tmp_path, capsys):
    command, argv, file, code, expected = CATALOGUE[name]
    existing = tmp_path / "existing.txt"
    existing.write_text("keep me\n")
    binary = tmp_path / "blob.bin"
    binary.write_bytes(bytes(range(128, 256)))
    fill = {"{file}": str(existing), "{tmp}": str(tmp_path), "{binary}": str(binary)}
    argv = [next((a.replace(k, v) for k, v in fill.items() if k in a), a) for a in argv]
    if file is not None:
        argv += [file[0], str(file[1](tmp_path))]
    if "--out" not in argv and "--resume" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = run(COMMANDS[command].main, argv)
    err = capsys.readouterr().err
    lines = err.strip("\n").split("\n")
    assert rc == code, err
    assert len(lines) == 1, err
    assert lines[0].startswith("error:" if code == 2 else "infeasible:"), err
    for text in expected:
        assert text in lines[0], lines[0]
    # nothing written: no --out, no scratch beside it, the existing file untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert existing.read_text() == "keep me\n"


@pytest.mark.parametrize("signum, code, word", [(signal.SIGINT, 130, "interrupted"),
                                                (signal.SIGTERM, 143, "terminated")])
def test_a_signal_leaves_no_output(tmp_path, signum, code, word):
    """Signalled while it writes its files (the scratch beside --out exists), the command
    removes the scratch, writes no --out and says so in one line."""
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    # --dt-us 1: a 10 MB curves.csv, about a second of writing inside the staged output
    proc = subprocess.Popen([sys.executable, "-m", "studies.cases", "--dt-us", "1", "--quiet",
                             "--out", str(out)], cwd=ROOT, env=env, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60.0
    while not list(tmp_path.glob(".out-*")) and proc.poll() is None:
        assert time.monotonic() < deadline, "the command never staged its output"
        time.sleep(0.005)
    assert proc.poll() is None, proc.communicate()[1]
    time.sleep(0.1)                       # well inside the writing
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert err.strip().splitlines() == [f"{word}: nothing half-written"], err
    assert list(tmp_path.iterdir()) == []


def test_staged_output_arrives_whole_with_the_usual_mode(tmp_path):
    """A new --out comes by one rename of the scratch, with the mode mkdir would give it (not
    mkdtemp's 0700); into an existing one the files are moved beside those already there."""
    from studies._cli import staged_output

    umask = os.umask(0)
    os.umask(umask)
    with staged_output(tmp_path / "new") as out:
        (out / "a.txt").write_text("a")
    assert (tmp_path / "new" / "a.txt").read_text() == "a"
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o777 & ~umask
    with staged_output(tmp_path / "new") as out:
        (out / "b.txt").write_text("b")
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["a.txt", "b.txt"]
    with pytest.raises(RuntimeError), staged_output(tmp_path / "new") as out:
        (out / "c.txt").write_text("c")
        raise RuntimeError("fails half-way")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["a.txt", "b.txt"]
