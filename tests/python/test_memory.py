"""Memory stays flat over 1000 short runs: results, simulations and their arrays are freed."""
import gc

import biped


def rss_kib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def churn(n):
    for i in range(n):
        r = biped.run("steady", duration=0.5, changes=[(0.2, "stance_force", 1400 + i % 50)])
        assert len(r.trajectory["t"]) == 501
        r.to_csv()
        sim = biped.Simulation(controller="regulated")
        sim.advance(0.2)
        _ = sim.state, sim.events, sim.summary
        try:
            biped.run("steady", stance_force=1)
        except ValueError:
            pass


def test_memory_flat_over_1000_runs():
    churn(100)  # warm up: allocator pools, imports, caches
    gc.collect()
    before = rss_kib()
    churn(1000)
    gc.collect()
    after = rss_kib()
    # a run's trajectory alone is 76 KiB: a leak of any result would add tens of MiB
    print(f"\nRSS {before} KiB after 100 runs, {after} KiB after 1000 more ({after - before:+d} KiB)")
    assert after - before < 4096
