"""Fixtures for the tests of the in-process module biped: the biped-sim binary CMake built (the
reference every result is compared with) and helpers that run it."""
import json
import os
import subprocess

import pytest

import biped  # noqa: F401  (PYTHONPATH names the built package; ctest sets it)


@pytest.fixture(scope="session")
def sim():
    path = os.environ.get("BIPED_SIM")
    if not path or not os.path.exists(path):
        pytest.exit("BIPED_SIM must name the built biped-sim (ctest sets it)", returncode=2)
    return path


def sim_run(sim, tmp_path, scenario, *args):
    """biped-sim run SCENARIO ARGS --csv --summary: (the CSV's bytes, the summary dict)."""
    csv = tmp_path / "run.csv"
    summary = tmp_path / "run.json"
    subprocess.run([sim, "run", scenario, *args, "--quiet", "--csv", str(csv), "--summary", str(summary)],
                   check=True)
    return csv.read_bytes(), json.loads(summary.read_text())
