"""`pip install clients/python` builds the module through CMake and installs a working package:
a wheel built offline (--no-build-isolation: the build uses the installed setuptools, pybind11
and CMake instead of fetching them), installed in a fresh virtual environment, imports and gives
biped-sim's numbers."""
import os
import pathlib
import subprocess
import sys

from conftest import sim_run

REPO = pathlib.Path(__file__).resolve().parents[2]


def test_pip_wheel_installs_and_runs(sim, tmp_path):
    wheels = tmp_path / "wheels"
    env = dict(os.environ, CMAKE_BUILD_PARALLEL_LEVEL="2", PIP_NO_INDEX="1")
    env.pop("PYTHONPATH", None)  # the installed package, not the build's
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-build-isolation", "--no-deps", "-q",
                    "-w", str(wheels), str(REPO / "clients" / "python")], check=True, env=env)
    wheel = next(wheels.glob("biped-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([python, "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True, env=env)
    csv_bytes, _ = sim_run(sim, tmp_path, "steady", "--duration", "3", "--change", "1:stance_force=1500")
    script = ("import biped, sys, pathlib\n"
              "assert pathlib.Path(biped.__file__).is_relative_to(sys.prefix), biped.__file__\n"
              "assert (pathlib.Path(biped.__file__).parent / '__init__.pyi').exists()\n"
              "r = biped.run('steady', duration=3, changes=[(1, 'stance_force', 1500)])\n"
              "sys.stdout.write(r.to_csv())\n")
    out = subprocess.run([python, "-c", script], check=True, capture_output=True, env=env, cwd=tmp_path)
    print(f"\n{wheel.name}: installed in a fresh venv, its run equals biped-sim's CSV")
    assert out.stdout == csv_bytes
