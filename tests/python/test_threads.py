"""The GIL is released while the core runs: Python code goes on while a simulation computes,
and two threads run two simulations in about the time of one on two cores.

The first holds whatever the machine's load. Wall and CPU times are fair witnesses of the second
only when other processes leave both cores free, so it waits (a bounded while) for such a moment
and asserts there: the wall-time ratio, and the CPU-time overlap (threads that took turns on the
GIL could never use more CPU time together than the wall time they took). On a machine that stays
busy it prints its figures and asserts only the first."""
import json
import os
import threading
import time

import biped

DURATION = 400.0  # simulated s: about 0.3 s of one core


def one_run():
    return biped.run("steady", duration=DURATION, controller="regulated", trajectory=False)


def wall(threads):
    """Wall time of `threads` runs at once, their CPU times (s) and their results."""
    out = [None] * threads
    cpu = [0.0] * threads

    def work(i):
        c0 = time.thread_time()
        out[i] = one_run()
        cpu[i] = time.thread_time() - c0

    ts = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    t0 = time.perf_counter()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return time.perf_counter() - t0, cpu, out


def busy_cores(seconds=0.5):
    """Cores the machine's processes kept busy over `seconds` (from /proc/stat)."""
    def sample():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return sum(v), v[3] + v[4]  # total, idle + iowait
    total0, idle0 = sample()
    time.sleep(seconds)
    total1, idle1 = sample()
    cores = os.cpu_count() or 1
    return cores * (1.0 - (idle1 - idle0) / max(1, total1 - total0))


def test_two_threads_take_about_the_time_of_one():
    assert (os.cpu_count() or 1) >= 2, "needs two cores"
    one_run()  # warm up
    for attempt in range(6):
        busy = busy_cores()
        if busy < 0.3:
            break
        print(f"\nthe machine is busy ({busy:.2f} cores used by others), waiting")
        time.sleep(5)
    # the best of a few tries: a busy neighbour only ever adds time
    ones, twos, overlaps = [], [], []
    for _ in range(4):
        ones.append(wall(1)[0])
        t, cpu, results = wall(2)
        twos.append(t)
        overlaps.append(sum(cpu) / t)
        # determinism: both threads' runs are the same run, bit for bit
        assert json.dumps(results[0].summary) == json.dumps(results[1].summary)
    ratio = min(twos) / min(ones)
    after = busy_cores()
    print(f"\nGIL: one run {min(ones):.3f} s, two runs on two threads {min(twos):.3f} s: wall ratio {ratio:.2f} "
          f"(1.0 when both run at once, 2.0 when they take turns); CPU time over wall time with two threads "
          f"{max(overlaps):.2f} (at most 1.0 when they take turns); others' load {busy:.2f} cores before, "
          f"{after:.2f} after")
    if max(busy, after) < 0.3:
        assert max(overlaps) > 1.1
        assert ratio < 1.6
    else:
        print("the machine stayed busy: the wall ratio and overlap are not asserted "
              "(test_python_runs_while_the_core_computes shows the GIL released)")


def test_python_runs_while_the_core_computes():
    sim = biped.Simulation(controller="regulated")
    done = threading.Event()

    def work():
        sim.advance(DURATION)
        done.set()

    t = threading.Thread(target=work)
    t.start()
    ticks = 0
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    print(f"\nthe main thread ran {ticks} times while one advance of {DURATION:g} s computed")
    assert ticks > 20
    assert sim.t == DURATION
