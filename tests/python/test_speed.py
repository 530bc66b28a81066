"""Speed: biped.run("steady", duration=200) against biped-sim's time for the same run (the best
of several tries each; biped-sim's includes starting its process, about 5 ms). The figures are
printed (docs/clients.md quotes them). Speed is a measurement here, not a pass or fail (the
machine is shared); what is asserted is that the timed calls made the same run."""
import json
import subprocess
import time

import biped

TRIES = 5


def best(call):
    times = []
    for _ in range(TRIES):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return min(times)


def test_steady_200_s_against_biped_sim(sim, tmp_path):
    csv, summary = str(tmp_path / "t.csv"), str(tmp_path / "s.json")
    base = [sim, "run", "steady", "--duration", "200", "--quiet"]
    pairs = [
        ("biped.run (trajectory, steps, summary, events)", lambda: biped.run("steady", duration=200),
         "biped-sim --csv --summary", lambda: subprocess.run(base + ["--csv", csv, "--summary", summary], check=True)),
        ("biped.run(trajectory=False)", lambda: biped.run("steady", duration=200, trajectory=False),
         "biped-sim --summary", lambda: subprocess.run(base + ["--summary", summary], check=True)),
        ("Simulation.advance(200)", lambda: biped.Simulation("steady", 200).advance(200),
         "biped-sim (no output)", lambda: subprocess.run(base, check=True)),
    ]
    print()
    for py_name, py_call, sim_name, sim_call in pairs:
        py_call()
        t_py, t_sim = best(py_call), best(sim_call)
        print(f"steady 200 s: {py_name} {t_py * 1e3:.0f} ms, {sim_name} {t_sim * 1e3:.0f} ms: "
              f"ratio {t_py / t_sim:.2f}")
    # the timed calls made the same run: biped.run's summary is biped-sim's, to the last bit
    assert biped.run("steady", duration=200).summary == json.load(open(summary))
