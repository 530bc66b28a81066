#!/usr/bin/env python3
"""Soak: many connections churning against one biped-server for a bounded time.

Each of --connections workers loops: connect (JSON or protobuf, alternating), hello, create a
real-time run, subscribe at 4 Hz, read frames for 1-3 s, change a live parameter, then mostly delete the
run and close; now and then it sends a provoked bad request (expects its error), or drops the
connection without closing (its run goes on for the server's --orphan-grace-s, which
run-soak.sh sets to 2 s, then pauses, stops after --run-retention and is forgotten after another). The server's RSS and open file descriptors are sampled from /proc; after the
warm-up the RSS may not grow more than --rss-tolerance and the descriptors must come back.

Exit 0 when every criterion holds; the report (JSON) goes to --report and stdout.
"""
import argparse
import asyncio
import json
import os
import random
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "clients", "python"))
import biped_client  # noqa: E402
from biped_client import BipedError  # noqa: E402


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def fd_count(pid):
    return len(os.listdir(f"/proc/{pid}/fd"))


def fd_targets(pid):
    out = []
    for fd in sorted(os.listdir(f"/proc/{pid}/fd"), key=int):
        try:
            out.append(f"{fd}:{os.readlink(f'/proc/{pid}/fd/{fd}')}")
        except OSError:
            pass
    return out


class Tally:
    def __init__(self):
        self.cycles = 0
        self.frames = 0
        self.provoked = 0
        self.abandoned = 0
        self.unexpected = []

    def fail(self, what):
        if len(self.unexpected) < 50:
            self.unexpected.append(what)


async def worker(i, url, deadline, tally, rng):
    binary = i % 2 == 0
    while time.monotonic() < deadline:
        try:
            c = await biped_client.connect(url, binary=binary, timeout=30)
        except Exception as e:  # noqa: BLE001 - every failure is reported
            tally.fail(f"connect: {e}")
            await asyncio.sleep(1)
            continue
        abandon = rng.random() < 0.1
        try:
            await c.hello(f"soak-{i}")
            run = await c.create_run("steady", duration=0, pacing="realtime")
            sub = await c.subscribe(run.run_id, rate_hz=4)
            until = time.monotonic() + rng.uniform(1.0, 3.0)
            while time.monotonic() < until:
                try:
                    item = await sub.next(timeout=2.0)
                except asyncio.TimeoutError:
                    tally.fail(f"run {run.run_id}: no frame for 2 s")
                    break
                if item is None:
                    tally.fail(f"run {run.run_id}: stream ended early")
                    break
                tally.frames += 1
            await c.set_params(run.run_id, {"stance_force": rng.uniform(1300, 1500)})
            if rng.random() < 0.2:
                try:
                    await c.set_params(run.run_id, {"stance_force": 1e9})
                    tally.fail("a provoked bad request was accepted")
                except BipedError as e:
                    if e.code != "invalid_parameter":
                        tally.fail(f"provoked error has code {e.code}")
                    tally.provoked += 1
            if abandon:
                tally.abandoned += 1
                c._ws.transport.abort()  # gone without a close frame
            else:
                await c.delete(run.run_id)
            tally.cycles += 1
        except Exception as e:  # noqa: BLE001
            tally.fail(f"{type(e).__name__}: {e}")
        finally:
            if not abandon:
                try:
                    await c.close()
                except Exception:  # noqa: BLE001
                    pass


async def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--pid", type=int, required=True, help="the server's process id (for /proc)")
    ap.add_argument("--connections", type=int, default=200)
    ap.add_argument("--duration", type=float, default=300.0, help="seconds, warm-up included")
    ap.add_argument("--warmup", type=float, default=60.0)
    ap.add_argument("--rss-tolerance", type=float, default=0.10)
    ap.add_argument("--report", default="")
    args = ap.parse_args()

    tally = Tally()
    start = time.monotonic()
    deadline = start + args.duration
    # a few connections first, so that every io thread has set up its poller: the baseline of
    # descriptors is then the server's steady one
    for k in range(8):
        c = await biped_client.connect(args.url, binary=k % 2 == 0, timeout=30)
        await c.hello("soak-primer")
        await c.close()
    await asyncio.sleep(0.5)
    base_fds = fd_count(args.pid)
    base_targets = fd_targets(args.pid)
    samples = []

    async def sampler():
        while time.monotonic() < deadline + 1:
            samples.append((time.monotonic() - start, rss_kib(args.pid), fd_count(args.pid)))
            await asyncio.sleep(2.0)

    rng = random.Random(7)
    tasks = [asyncio.create_task(sampler())]
    for i in range(args.connections):
        tasks.append(asyncio.create_task(worker(i, args.url, deadline, tally, random.Random(rng.random()))))
        await asyncio.sleep(0.01)  # ramp up
    await asyncio.gather(*tasks)
    # the connections are closed; the server notices the abandoned ones (a reset, or the idle
    # timeout) and closes their descriptors
    settle = time.monotonic() + 30.0
    while fd_count(args.pid) > base_fds + 2 and time.monotonic() < settle:
        await asyncio.sleep(0.5)
    end_rss, end_fds = rss_kib(args.pid), fd_count(args.pid)
    after_warmup = [s for s in samples if s[0] >= args.warmup]
    warm_rss = after_warmup[0][1] if after_warmup else samples[-1][1]
    steady = [s[1] for s in after_warmup] or [end_rss]
    report = {
        "connections": args.connections,
        "duration_s": args.duration,
        "warmup_s": args.warmup,
        "cycles": tally.cycles,
        "cycles_per_s": round(tally.cycles / args.duration, 1),
        "frames": tally.frames,
        "provoked_errors": tally.provoked,
        "abandoned_connections": tally.abandoned,
        "unexpected_errors": len(tally.unexpected),
        "unexpected_examples": tally.unexpected[:10],
        "rss_kib_after_warmup": warm_rss,
        "rss_kib_median_after_warmup": int(statistics.median(steady)),
        "rss_kib_max": max(s[1] for s in samples),
        "rss_kib_end": end_rss,
        "rss_growth": round(end_rss / warm_rss - 1.0, 4) if warm_rss else None,
        "fds_start": base_fds,
        "fds_max": max(s[2] for s in samples),
        "fds_end": end_fds,
    }
    failures = []
    if tally.unexpected:
        failures.append(f"{len(tally.unexpected)} unexpected errors, e.g. {tally.unexpected[0]}")
    if report["rss_growth"] is not None and report["rss_growth"] > args.rss_tolerance:
        failures.append(f"RSS grew {report['rss_growth']:.1%} after the warm-up (limit {args.rss_tolerance:.0%})")
    if end_fds > base_fds + 2:
        failures.append(f"{end_fds} descriptors open at the end, {base_fds} at the start")
        report["fds_at_start"] = base_targets
        report["fds_at_end"] = fd_targets(args.pid)
    if tally.cycles < args.connections:
        failures.append(f"only {tally.cycles} cycles completed")
    report["failures"] = failures
    text = json.dumps(report, indent=2)
    print(text)
    if args.report:
        with open(args.report, "w") as f:
            f.write(text + "\n")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
