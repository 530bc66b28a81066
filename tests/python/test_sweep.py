"""biped.sweep and the analyses against biped-sim: the same table, byte for byte, and the same
orbits and branches."""
import json
import math
import subprocess
import time

import numpy as np

import biped

SPEC = {"scenario": "steady", "duration": 8, "set": {"controller": "regulated"},
        "grid": [{"key": "stance_force", "values": [1300, 1400, 1500]},
                 {"key": "integrator", "values": ["rk4", "dopri5"]}],
        "changes": [{"t": 3, "key": "leg_extension", "value": 0.02}]}


def sim_out(sim, *args):
    return subprocess.run([sim, *args], capture_output=True, text=True, check=True).stdout


def without_wall_time(j):
    if isinstance(j, dict):
        return {k: without_wall_time(v) for k, v in j.items() if k != "wall_seconds"}
    if isinstance(j, list):
        return [without_wall_time(v) for v in j]
    return j


def test_sweep_equals_biped_sim(sim, tmp_path):
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps(SPEC))
    expected = sim_out(sim, "sweep", str(path), "--quiet")
    t0 = time.perf_counter()
    one = biped.sweep(SPEC)
    t1 = time.perf_counter()
    two = biped.sweep(path, jobs=2)
    t2 = time.perf_counter()
    print(f"\nsweep of {len(one)} points: {t1 - t0:.2f} s with jobs=1, {t2 - t1:.2f} s with jobs=2")
    assert one.csv == expected
    assert two.csv == expected
    assert len(one) == 6
    assert one.columns == expected.splitlines()[0].split(",")
    assert one["index"].dtype == np.int64 and list(one["index"]) == list(range(6))
    assert list(one["integrator"]) == ["rk4", "dopri5"] * 3
    assert one["mean_vx"].dtype == np.float64
    # each row is the run biped.run makes of that point
    for k in (0, 3):
        r = biped.run("steady", duration=8, changes=[(3, "leg_extension", 0.02)], controller="regulated",
                      stance_force=int(one["stance_force"][k]), integrator=str(one["integrator"][k]))
        assert math.isclose(one["mean_vx"][k], r.summary["stats"]["mean_vx"], rel_tol=1e-9)
        assert one["steps"][k] == r.summary["stats"]["steps"]


def test_sweep_to_pandas():
    import pytest
    pd = pytest.importorskip("pandas")
    t = biped.sweep({"scenario": "steady", "duration": 2, "grid": {"stance_force": [1400, 1500]}})
    df = t.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == t.columns and len(df) == 2


def test_orbit_equals_biped_sim(sim, tmp_path):
    path = tmp_path / "orbit.json"
    sim_out(sim, "orbit", "steady", "--set", "controller=regulated", "--json", str(path), "--quiet")
    expected = json.loads(path.read_text())
    del expected["scenario"], expected["set"]
    got = biped.orbit("steady", controller="regulated")
    assert got["converged"] and got["stable"]
    assert without_wall_time(got) == without_wall_time(expected)


def test_continue_branch_equals_biped_sim(sim, tmp_path):
    path = tmp_path / "branch.json"
    sim_out(sim, "continue", "steady", "--set", "controller=regulated", "--param", "stance_force", "--from", "1350",
            "--to", "1450", "--steps", "2", "--json", str(path), "--quiet")
    expected = json.loads(path.read_text())
    for k in ("scenario", "set", "from", "to", "steps"):
        del expected[k]
    got = biped.continue_branch("stance_force", 1350, 1450, steps=2, controller="regulated")
    assert len(got["points"]) == 3
    assert without_wall_time(got) == without_wall_time(expected)


def test_basin_equals_biped_sim(sim):
    expected = sim_out(sim, "basin", "steady", "--set", "controller=regulated", "--grid", "hip_vx=2.9:3.1:3",
                       "--max-steps", "60", "--quiet")
    got = biped.basin({"hip_vx": (2.9, 3.1, 3)}, max_steps=60, jobs=2, controller="regulated")
    assert got.csv == expected
    assert len(got) == 3
