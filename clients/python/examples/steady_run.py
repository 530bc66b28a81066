#!/usr/bin/python3
"""The steady run (Section VIII.B, the paper's Fig. 11): released in flight at 3 m/s with
R = 1400 N and Δl = 1 cm. Runs it twice side by side on the server, with the literal rules
(controller=paper) and with the speed regulator (controller=regulated), streams both, and plots
the CM's forward and vertical velocity and the ERI of every touchdown. The stream shows the
runs as they go; the figure uses the runs' downloads (the trajectory at every 1 ms tick and the
summary with every step), which a reader that falls behind the stream cannot miss."""
import asyncio
import csv
import io
import json

import _common
import matplotlib.pyplot as plt

import biped_client
from biped_client import pb

DURATION = 30.0
SPEED = 10.0  # ten times real time: 3 s per run


async def record(c, controller):
    run = await c.create_run("steady", {"controller": controller}, duration=DURATION,
                             pacing=SPEED, start_paused=True)
    frames = 0
    async with await c.subscribe(run.run_id, rate_hz=20) as sub:
        await c.resume(run.run_id)
        async for m in sub:
            if isinstance(m, pb.Frame):
                frames += 1
                if frames % 20 == 0:
                    print(f"  {controller}: t = {m.sim_time:5.1f} s, vx = {m.cm_velocity.x:.2f} m/s, "
                          f"ERI {m.eri:.3f}, {m.steps} steps")
    info = await c.get_run(run.run_id)
    t, vx, vz = [], [], []
    for row in csv.DictReader(io.StringIO(await c.download(run.run_id))):
        t.append(float(row["t"]))
        vx.append(float(row["vx"]))
        vz.append(float(row["vz"]))
    summary = json.loads(await c.download(run.run_id, "summary"))
    steps = [(s["t_touchdown"], s["eri"]) for s in summary["steps"]]
    return {"t": t, "vx": vx, "vz": vz, "steps": steps, "info": info}


async def main(args):
    async with await biped_client.connect(args.url) as c:
        regulated, paper = await asyncio.gather(record(c, "regulated"), record(c, "paper"))
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for rec, label, color in [(paper, "literal rules (controller=paper)", "tab:orange"),
                              (regulated, "regulated (controller=regulated)", "tab:blue")]:
        info = rec["info"]
        print(f"{label}: {pb.RunStatus.Name(info.status)}, {info.step_count} steps, "
              f"mean speed over the last 10 s {info.mean_speed:.3f} m/s, {len(rec['steps'])} steps")
        ax[0].plot(rec["t"], rec["vx"], lw=0.8, color=color,
                   label=f"{label}: {info.mean_speed:.2f} m/s over the last 10 s")
        ax[1].plot(rec["t"], rec["vz"], lw=0.8, color=color)
        st, eri = zip(*rec["steps"])
        ax[2].plot(st, eri, ".", ms=3, color=color)
    ax[0].axhline(3.0, color="k", lw=0.6, ls="--")
    ax[0].set_ylabel("$v_x$ (m/s)")
    ax[0].legend(loc="upper left", fontsize=8)
    ax[1].set_ylabel("$v_z$ (m/s)")
    ax[2].axhline(1.0, color="k", lw=0.6, ls="--")
    ax[2].set_ylabel("ERI at touchdown")
    ax[2].set_ylim(0.6, 1.6)
    ax[2].set_xlabel("simulated time (s)")
    fig.suptitle("Steady run, R = 1400 N, Δl = 1 cm, released at 3 m/s (Fig. 11); "
                 "valleys in $v_x$ are stances", fontsize=10)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "steady_run.png").parse_args()))
