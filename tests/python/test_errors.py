"""Bad input raises biped.InvalidParameter, a ValueError whose message names the key and its
range and whose .key is the key; nothing a caller passes ends the interpreter."""
import math

import pytest

import biped


def refused(key, call, *words):
    with pytest.raises(ValueError) as e:
        call()
    assert isinstance(e.value, biped.InvalidParameter)
    assert e.value.key == key
    assert str(e.value).startswith(key + ":")
    for w in words:
        assert w in str(e.value), (w, str(e.value))
    return str(e.value)


def test_run_parameters():
    refused("scenario", lambda: biped.run("nope"), "steady", "accelerate")
    refused("scenario", lambda: biped.run("robustness"), "stance_force", "biped.sweep")
    refused("foo", lambda: biped.run(foo=1), "unknown", "stance_force")
    refused("touchdown_angle", lambda: biped.run(touchdown_angle=5), "[0, 1.2] rad")
    refused("stance_force", lambda: biped.run(stance_force=100), "719.073 N")
    refused("stance_force", lambda: biped.run(stance_force=math.inf))
    refused("stance_force", lambda: biped.run(stance_force=math.nan))
    refused("stance_force", lambda: biped.run(stance_force=[1]), "number")
    refused("stance_force", lambda: biped.run(stance_force=True), "number")
    refused("stance_force", lambda: biped.run(stance_force="strong"))
    refused("controller", lambda: biped.run(controller="fast"), "paper", "regulated")
    refused("touchdown_length", lambda: biped.run(retract_length=0.9), "retract_length")
    for bad in (-1, 0, math.nan, math.inf, "long"):
        refused("duration", lambda bad=bad: biped.run(duration=bad))


def test_changes():
    refused("change", lambda: biped.run(changes=[(0.0005, "stance_force", 1500)]), "1 ms")
    refused("change", lambda: biped.run(changes=[(-1, "stance_force", 1500)]), ">= 0")
    refused("change", lambda: biped.run(duration=5, changes=[(6, "stance_force", 1500)]), "after the run's end")
    refused("integrator", lambda: biped.run(changes=[(1, "integrator", "dopri5")]), "fixed")
    refused("stance_force", lambda: biped.run(changes=[(1, "stance_force", 1e9)]), "(0, 20000] N")
    refused("nope", lambda: biped.run(changes=[(1, "nope", 1)]), "unknown")
    refused("changes", lambda: biped.run(changes=[5]), "(t, key, value)")
    refused("changes", lambda: biped.run(changes=[(1, 2, 3)]))
    refused("changes", lambda: biped.run(changes=[("soon", "stance_force", 1500)]))


def test_simulation():
    sim = biped.Simulation(controller="regulated")
    for dt in (0.0005, -1, 0, math.nan, math.inf, 1e12):
        refused("dt", lambda dt=dt: sim.advance(dt), "1 ms")
    refused("integrator", lambda: sim.set("integrator", "dopri5"), "fixed")
    refused("stance_force", lambda: sim.set("stance_force", 1e9), "(0, 20000] N")
    refused("stance_force", lambda: sim.set("stance_force", None), "number")
    refused("duration", lambda: sim.push(100, 0, 20), "10 s")
    refused("push_force_x", lambda: sim.push(1e9, 0, 0.1))
    refused("duration", lambda: biped.Simulation(duration=-2))
    # refused changes changed nothing
    assert sim.t == 0.0 and sim.changes == [] and sim.config["stance_force"] == 1400.0
    assert sim.advance(0.5)


def test_model():
    refused("torso_mass", lambda: biped.run(model={"torso_mass": -1}), "(0, 10000]")
    refused("wings", lambda: biped.run(model={"wings": 2}), "torso_mass")
    refused("model_file", lambda: biped.run(model="/nonexistent/model.json"), "cannot open")
    refused("model", lambda: biped.run(model=5))


def test_sweeps_and_analyses(tmp_path):
    refused("point 1: stance_force", lambda: biped.sweep(
        {"scenario": "steady", "grid": [{"key": "stance_force", "values": [1400, 10]}]}), "719.073 N")
    refused("jobs", lambda: biped.sweep({"scenario": "steady"}, jobs=0), "[1, 256]")
    refused("sweep", lambda: biped.sweep(5))
    refused("sweep", lambda: biped.sweep(tmp_path / "missing.json"), "cannot read")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError):
        biped.sweep(tmp_path / "broken.json")
    refused("period", lambda: biped.orbit(period=0), "[1, 16]")
    refused("tolerance", lambda: biped.orbit(tolerance=0), "[1e-14, 1]")
    refused("warmup", lambda: biped.orbit(warmup=-1), "[0, 10000]")
    refused("foo", lambda: biped.continue_branch("foo", 1, 2), "unknown")
    refused("controller", lambda: biped.continue_branch("controller", 1, 2), "choice")
    refused("steps", lambda: biped.continue_branch("stance_force", 1300, 1500, steps=0), "[1, 1000]")
    refused("grid[0].key", lambda: biped.basin({"nope": [1, 2]}), "hip_vx")
    refused("grid", lambda: biped.basin({"hip_vx": (2.8, 3.2, 0)}))


def test_the_interpreter_goes_on():
    # after all of the above, the core still runs
    r = biped.run("steady", duration=1)
    assert r.outcome == "running"
