#!/usr/bin/python3
"""Acceleration from 3 to 4 m/s (Section VIII.C, Fig. 13) with live parameter changes: the
script watches the stream and, at 4 s of simulated time, raises the leg extension Δl from 1 to
2 cm; at 18 s it lowers it to 1.5 cm.

Two runs go side by side, both at ten times real time:
  * controller=regulated: with Δl it also sets target_speed 3 -> 4 m/s at 4 s. Δl is the
    regulator's feed-forward extension; the regulator reaches and holds 4 m/s.
  * controller=paper (the literal rules), with the paper's schedule: the same Δl changes and R
    raised by 5 % every 2 s from 4 to 18 s. Nothing regulates speed, so it keeps accelerating
    (docs/reproduction.md).
Every change is sent with setParams while the run goes, triggered by the streamed frames; the
plot marks when each took effect. The velocity plotted is the run's trajectory download (every
1 ms tick, replayed by the server with the same live changes), so no streamed frame that a busy
reader missed leaves a gap."""
import csv
import io
import asyncio

import _common
import matplotlib.pyplot as plt

import biped_client
from biped_client import pb

DURATION = 40.0
SPEED = 10.0


def schedule(controller):
    """(simulated time, {key: value}) changes, sent once the stream passes that time."""
    changes = [(4.0, {"leg_extension": 0.02}), (18.0, {"leg_extension": 0.015})]
    if controller == "regulated":
        changes[0][1]["target_speed"] = 4.0
    else:
        R = 1400.0
        for k in range(7):  # 4, 6, ..., 16 s: +5 % each
            R *= 1.05
            changes.append((4.0 + 2.0 * k, {"stance_force": round(R, 1)}))
    return sorted(changes, key=lambda c: c[0])


async def drive(c, controller):
    run = await c.create_run("steady", {"controller": controller}, duration=DURATION, pacing=SPEED,
                             start_paused=True)
    pending = schedule(controller)
    applied, t, vx = [], [], []
    async with await c.subscribe(run.run_id, rate_hz=200) as sub:
        await c.resume(run.run_id)
        async for m in sub:
            if not isinstance(m, pb.Frame):
                continue
            while pending and m.sim_time >= pending[0][0]:
                due, params = pending.pop(0)
                reply = await c.set_params(run.run_id, params)
                applied.append((due, reply.effective_sim_time, params))
    info = await c.get_run(run.run_id)
    for row in csv.DictReader(io.StringIO(await c.download(run.run_id))):
        t.append(float(row["t"]))
        vx.append(float(row["vx"]))
    return {"t": t, "vx": vx, "applied": applied, "info": info}


async def main(args):
    async with await biped_client.connect(args.url) as c:
        regulated, paper = await asyncio.gather(drive(c, "regulated"), drive(c, "paper"))
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    for rec, label, color in [(regulated, "regulated (target_speed 3 → 4 m/s at 4 s)", "tab:blue"),
                              (paper, "literal rules (+5 % R every 2 s, 4-18 s)", "tab:orange")]:
        info = rec["info"]
        print(f"{label}: {pb.RunStatus.Name(info.status)} at {info.sim_time:.1f} s, "
              f"mean speed over the last 10 s {info.mean_speed:.3f} m/s")
        for due, eff, params in rec["applied"]:
            print(f"  due {due:5.2f} s, took effect at {eff:6.3f} s: {params}")
        ax[0].plot(rec["t"], rec["vx"], lw=0.7, color=color,
                   label=f"{label}: {info.mean_speed:.2f} m/s over the last 10 s")
        # the Δl actually in effect, from the replies' effective times
        dl_t, dl = [0.0], [0.01]
        for _, eff, params in rec["applied"]:
            if "leg_extension" in params:
                dl_t += [eff, eff]
                dl += [dl[-1], params["leg_extension"]]
        dl_t.append(DURATION)
        dl.append(dl[-1])
        ax[1].plot(dl_t, [100 * v for v in dl], color=color, lw=1.5)
    for x in (4.0, 18.0):
        for a in ax:
            a.axvline(x, color="k", lw=0.6, ls=":")
    ax[0].axhline(3.0, color="0.5", lw=0.6, ls="--")
    ax[0].axhline(4.0, color="0.5", lw=0.6, ls="--")
    ax[0].set_ylabel("$v_x$ (m/s)")
    ax[0].legend(loc="upper left", fontsize=8)
    ax[1].set_ylabel("Δl in effect (cm)\n(both runs)")
    ax[1].set_ylim(0.5, 2.5)
    ax[1].set_xlabel("simulated time (s)")
    fig.suptitle("Acceleration 3 → 4 m/s with live Δl changes (Fig. 13): Δl 1 → 2 cm at 4 s, → 1.5 cm at 18 s",
                 fontsize=10)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "acceleration.png").parse_args()))
