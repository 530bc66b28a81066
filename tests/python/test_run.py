"""biped.run and biped.Simulation against biped-sim: the same request gives the same CSV bytes,
the same summary and the same per-step metrics, with RK4 and Dormand-Prince, with live changes."""
import csv
import io
import json
import math
import subprocess

import numpy as np
import pytest

import biped
from conftest import sim_run

CHANGES = [(3.0, "stance_force", 1500), (6.5, "leg_extension", 0.02), (8.25, "controller", "paper")]
CHANGE_FLAGS = ["--change", "3:stance_force=1500", "--change", "6.5:leg_extension=0.02",
                "--change", "8.25:controller=paper"]


def assert_same_run(result, csv_bytes, summary):
    # the trajectory: the CSV biped-sim wrote, byte for byte, made from the arrays
    assert result.to_csv().encode() == csv_bytes
    # ... and each named column holds that column's numbers
    rows = list(csv.DictReader(io.StringIO(csv_bytes.decode())))
    assert len(rows) == len(result.trajectory["t"])
    for name, values in result.trajectory.items():
        cells = [r[name] for r in rows]
        if name == "phase":
            assert list(values) == cells
        else:
            np.testing.assert_allclose(values, np.array(cells, dtype=float), rtol=1e-8, atol=1e-8, err_msg=name)
    # the summary: the same dict, every number to the last bit
    assert result.summary == summary
    # the per-step arrays are the summary's steps
    steps = summary["steps"]
    assert steps, "the run made no steps"
    for name, values in result.steps.items():
        assert len(values) == len(steps)
        for v, s in zip(values, steps):
            if s[name] is None:
                assert math.isnan(v), name
            else:
                assert v == s[name], name


@pytest.mark.parametrize("integrator", ["rk4", "dopri5"])
def test_run_with_changes_equals_biped_sim(sim, tmp_path, integrator):
    csv_bytes, summary = sim_run(sim, tmp_path, "steady", "--set", "controller=regulated", "--set",
                                 f"integrator={integrator}", "--duration", "12", *CHANGE_FLAGS)
    r = biped.run("steady", duration=12, changes=CHANGES, controller="regulated", integrator=integrator)
    assert_same_run(r, csv_bytes, summary)
    assert [c["key"] for c in r.summary["changes"]] == ["stance_force", "leg_extension", "controller"]
    assert r.summary["config"]["integrator"] == integrator


def test_scenario_schedule_and_push_equal_biped_sim(sim, tmp_path):
    # the accelerate scenario's own schedule, and a push as its two live changes
    csv_bytes, summary = sim_run(sim, tmp_path, "accelerate", "--duration", "10", "--push", "6:200,0,0.1")
    push = [(6, "push_force_x", 200), (6, "push_force_z", 0), (6.1, "push_force_x", 0), (6.1, "push_force_z", 0)]
    r = biped.run("accelerate", duration=10, changes=push)
    assert_same_run(r, csv_bytes, summary)


def test_articulated_run_has_its_knees_and_equals_biped_sim(sim, tmp_path):
    # a model with knees: the knees' four columns after the others, as biped-sim writes them
    knobs = {"length_kp": 20000, "length_kd": 600, "touchdown_length": 0.78}
    flags = [a for k, v in knobs.items() for a in ("--set", f"{k}={v}")]
    csv_bytes, summary = sim_run(sim, tmp_path, "steady", "--duration", "2", "--set", "model=articulated", *flags)
    r = biped.run("steady", duration=2, model="articulated", **knobs)
    assert_same_run(r, csv_bytes, summary)
    names = list(r.trajectory)
    assert names[-5:] == ["slide", "knee_x_0", "knee_z_0", "knee_x_1", "knee_z_1"]
    # each knee is a thigh's length from the hip (Table I's leg split by Winter's ratios)
    for leg in (0, 1):
        thigh = np.hypot(r.trajectory[f"knee_x_{leg}"] - r.trajectory["hip_x"],
                         r.trajectory[f"knee_z_{leg}"] - r.trajectory["hip_z"])
        np.testing.assert_allclose(thigh, 0.4054, atol=1e-4)
    # a telescoping run keeps its 20 columns
    assert len(biped.run("steady", duration=0.1).trajectory) == 20


def test_scenario_default_duration(sim, tmp_path):
    csv_bytes, summary = sim_run(sim, tmp_path, "no-extension")
    r = biped.run("no-extension")
    assert r.summary["sim_time"] == pytest.approx(20.0)
    assert_same_run(r, csv_bytes, summary)


def test_events_match_steps():
    r = biped.run("steady", duration=5, changes=[(2, "stance_force", 1450)], controller="regulated")
    types = [e["type"] for e in r.events]
    assert types.count("touchdown") == len(r.steps["index"])
    assert types[-1] == "finished"
    change = [e for e in r.events if e["type"] == "param_change"]
    assert change == [{"t": 2.0, "type": "param_change", "leg": None, "key": "stance_force", "value": 1450.0}]
    touchdowns = [e for e in r.events if e["type"] == "touchdown"]
    assert [e["step"]["t_touchdown"] for e in touchdowns] == list(r.steps["t_touchdown"])


def test_no_trajectory_same_summary():
    a = biped.run("steady", duration=4)
    b = biped.run("steady", duration=4, trajectory=False)
    assert b.trajectory == {}
    assert a.summary == b.summary
    with pytest.raises(ValueError):
        b.to_csv()


def test_to_pandas_and_csv_file(tmp_path):
    pd = pytest.importorskip("pandas")
    r = biped.run("steady", duration=2)
    df = r.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == r.to_csv().splitlines()[0].split(",")
    assert len(df) == 2001
    assert len(r.steps_to_pandas()) == len(r.steps["eri"])
    path = tmp_path / "t.csv"
    r.to_csv(path)
    assert path.read_text() == r.to_csv()


def test_simulation_by_hand_equals_run():
    whole = biped.run("steady", duration=6, changes=[(3, "stance_force", 1500)], controller="regulated")
    sim = biped.Simulation("steady", duration=6, controller="regulated")
    events = []
    for _ in range(3):
        assert sim.advance(1.0)
        events += sim.events
    assert sim.set("stance_force", 1500) == 3.0
    events += sim.events
    while sim.advance(0.5):
        events += sim.events
    events += sim.events
    assert sim.done and sim.t == pytest.approx(6.0)
    assert sim.summary == whole.summary
    # NaN (a metric not known yet) is not equal to itself: compare the exact text
    assert json.dumps(events) == json.dumps(whole.events)
    state = sim.state
    assert state["cm"][0] == whole.trajectory["x"][-1]
    assert state["cm_velocity"][1] == whole.trajectory["vz"][-1]
    assert state["q"].shape == (7,) and state["foot"].shape == (2, 2)
    assert state["q"][2] == whole.trajectory["pitch"][-1]
    assert sim.changes == [(3.0, "stance_force", 1500.0)]
    assert sim.config["stance_force"] == 1500.0 and sim.config["controller"] == "regulated"


def test_simulation_fork_push_reset():
    sim = biped.Simulation(controller="regulated")
    sim.advance(2.0)
    start, end = sim.push(150, 0, 0.2)
    assert (start, end) == (2.0, pytest.approx(2.2))
    twin = sim.fork()
    sim.advance(3.0)
    twin.advance(3.0)
    assert sim.summary == twin.summary
    assert np.array_equal(sim.state["q"], twin.state["q"])
    assert sim.summary["energy"]["external_work"] != 0.0
    sim.reset()
    assert sim.t == 0.0 and sim.changes == [] and len(sim.steps["eri"]) == 0


def test_registries_follow_the_core(sim):
    out = subprocess.run([sim, "params"], capture_output=True, text=True, check=True).stdout
    assert list(biped.params()) == [line.split()[0] for line in out.splitlines()]
    p = biped.params()["stance_force"]
    assert p["unit"] == "N" and p["kind"] == "number" and p["live"] and p["default"] == "1400"
    assert biped.params()["controller"]["choices"] == ["paper", "regulated"]
    assert not biped.params()["integrator"]["live"]
    out = subprocess.run([sim, "scenarios"], capture_output=True, text=True, check=True).stdout
    assert [s["name"] for s in biped.scenarios()] == [line.split()[0] for line in out.splitlines()]
    assert [f["name"] for f in biped.step_fields()] == list(biped.run("steady", duration=1).steps)


def test_stub_and_docstrings_cover_the_api():
    import ast
    import pathlib
    stub = ast.parse((pathlib.Path(biped.__file__).parent / "__init__.pyi").read_text())
    names = {n.name for n in stub.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    names |= {t.id for n in stub.body if isinstance(n, ast.AnnAssign) for t in [n.target]}
    assert set(biped.__all__) <= names, set(biped.__all__) - names
    stub_sim = next(n for n in stub.body if isinstance(n, ast.ClassDef) and n.name == "Simulation")
    stub_methods = {n.name for n in stub_sim.body if isinstance(n, ast.FunctionDef)}
    public = {m for m in vars(biped.Simulation) if not m.startswith("_")}
    assert public <= stub_methods, public - stub_methods
    for name in biped.__all__:
        obj = getattr(biped, name)
        if callable(obj) and name != "InvalidParameter":
            assert obj.__doc__ and len(obj.__doc__) > 40, name
    for m in public:
        assert getattr(biped.Simulation, m).__doc__, m
    # units in the docstrings of what carries numbers
    for doc in (biped.Result.__doc__, biped.Simulation.state.__doc__):
        for unit in ("(s)", "m/s", "rad", "N"):
            assert unit in doc, (unit, doc)


def test_module_docstring_example():
    import doctest
    failures, tried = doctest.testmod(biped, verbose=False)
    assert tried >= 3 and failures == 0


def test_terrain_and_friction_equal_biped_sim(sim, tmp_path):
    # parameters and scenarios the core gained reach Python through its registries
    assert "friction_coefficient" in biped.params() and "terrain" in biped.params()
    csv_bytes, summary = sim_run(sim, tmp_path, "rough", "--set", "controller=regulated", "--set",
                                 "friction_coefficient=0.8", "--duration", "8",
                                 "--change", "4:friction_coefficient=0.6")
    r = biped.run("rough", duration=8, changes=[(4, "friction_coefficient", 0.6)], controller="regulated",
                  friction_coefficient=0.8)
    assert_same_run(r, csv_bytes, summary)
    assert r.summary["config"]["terrain"] == "rough"


def test_slips_by_hand_equal_a_run():
    # low friction: the stance foot slides; the slip events carry their direction and distance
    kw = dict(controller="regulated", friction_coefficient=0.45)
    whole = biped.run("steady", duration=4, **kw)
    slips = [e for e in whole.events if e["type"] in ("slip_start", "slip_end")]
    assert slips, "no slip at friction 0.45"
    assert all(e["direction"] in (-1, 1) for e in slips if e["type"] == "slip_start")
    assert all(e["distance"] >= 0 for e in slips if e["type"] == "slip_end")
    sim = biped.Simulation("steady", duration=4, **kw)
    events = []
    while sim.advance(0.25):
        events += sim.events
    events += sim.events
    assert json.dumps(events) == json.dumps(whole.events)
    assert sim.state["friction_loss"] == whole.summary["energy"].get("friction_loss", sim.state["friction_loss"])
    assert sim.state["friction_loss"] > 0


def test_beside_the_source_tree_and_biped_client(tmp_path):
    # PYTHONPATH with the source clients/python first (for biped_client) still finds the built core,
    # and biped_client's protobuf module does not collide with the name biped
    import os
    import pathlib
    import sys
    source = pathlib.Path(__file__).resolve().parents[2] / "clients" / "python"
    env = dict(os.environ, PYTHONPATH=f"{source}{os.pathsep}{os.environ['PYTHONPATH']}")
    script = ("import biped, biped_client\n"
              "assert biped.run('steady', duration=1).outcome == 'running'\n"
              "assert biped_client.pb.Frame().DESCRIPTOR.full_name == 'biped.v1.Frame'\n")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=tmp_path)


PROFILE = [(0.0, 0.0), (4.0, 0.0), (6.0, 0.06), (9.0, 0.06), (9.5, 0.02), (40.0, 0.02)]


def test_terrain_profile_equals_biped_sim_terrain_file(sim, tmp_path):
    # a profile given as vertices, as a file path (str and pathlib.Path), and biped-sim --terrain
    path = tmp_path / "ground.json"
    path.write_text(json.dumps({"vertices": [list(v) for v in PROFILE]}))
    csv_bytes, summary = sim_run(sim, tmp_path, "steady", "--terrain", str(path), "--set",
                                 "controller=regulated", "--duration", "8")
    for terrain in (PROFILE, np.array(PROFILE), str(path), path):
        r = biped.run("steady", duration=8, terrain=terrain, controller="regulated")
        assert_same_run(r, csv_bytes, summary)
        assert r.summary["config"]["terrain"] == "profile"
    # the ground was not flat under the run: the CM rode 6 cm higher on the raised stretch
    flat = biped.run("steady", duration=8, controller="regulated")
    on_step = (flat.trajectory["x"] > 6.5) & (flat.trajectory["x"] < 8.5)
    raised = (r.trajectory["x"] > 6.5) & (r.trajectory["x"] < 8.5)
    assert r.trajectory["z"][raised].mean() - flat.trajectory["z"][on_step].mean() == pytest.approx(0.06, abs=0.02)


@pytest.mark.parametrize("terrain, names", [
    ([(0.0, 0.0)], "at least two"),
    ([(0.0, 0.0), (1.0, "up")], "vertex 1"),
    ([(0.0, 0.0), (1.0, 0.0, 2.0)], "vertex 1"),
    ([(0.0, 0.0), (-1.0, 0.0)], "terrain"),
    ("no-such-ground.json", "neither a kind"),
    (42, "terrain"),
])
def test_bad_terrain_profile_raises(terrain, names):
    with pytest.raises(biped.InvalidParameter) as e:
        biped.run("steady", duration=1, terrain=terrain)
    assert "terrain" in str(e.value) and names in str(e.value)
