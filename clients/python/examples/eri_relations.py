#!/usr/bin/python3
"""The ERI relations of Figs. 6-8 through the service. The Equilibrium Running Index
e = η m vx vz / (l0 θ0 (R − m g)) is 1 at equilibrium (eq. 11), so it predicts
  * at constant R, larger touchdown angles θ0 for higher speeds: vx = l0 θ0 (R − m g) / (η m vz);
  * at constant speed, smaller touchdown angles for larger R: θ0 = η m vx vz / (l0 (R − m g)).

Left: the literal rules (controller=paper) with fixed touchdown_angle values, 40 s runs at three
R. The speed these gaits reach is an outcome of the dynamics, not of a regulator. Each point is
the mean over the run's last 10 touchdowns (from the run's summary download): the measured
touchdown speed against the measured θ0, and, hollow, the speed the ERI predicts from the same
steps' θ0, vz and l0.
Right: the regulator (controller=regulated) holding 3 m/s for R from 1050 to 1750 N (one server
sweep): the touchdown angle it needs, and the ERI prediction from the measured speed and vz.
The regulator's feed-forward uses eq. (10), so agreement there is partly by design; its PI term
finds the angle that actually holds the speed."""
import asyncio
import json
import statistics

import _common
import matplotlib.pyplot as plt

import biped_client
from _common import ETA, MASS, WEIGHT

R_LITERAL = [1200, 1400, 1600]
ANGLES = [0.20, 0.24, 0.28, 0.32, 0.36, 0.40]
LAST_STEPS = 10


async def literal_point(c, R, angle):
    run = await c.create_run("steady", {"controller": "paper", "stance_force": R, "touchdown_angle": angle},
                             duration=40, pacing="afap")
    while (await c.get_run(run.run_id)).status == biped_client.pb.RUN_STATUS_RUNNING:
        await asyncio.sleep(0.1)
    steps = json.loads(await c.download(run.run_id, "summary"))["steps"]
    last = [s for s in steps if s["t_contact"] is not None][-LAST_STEPS:]
    vx = statistics.mean(s["vx_i"] for s in last)
    theta = statistics.mean(s["theta_o"] for s in last)
    predicted = statistics.mean(s["l_o"] * s["theta_o"] * (R - WEIGHT) / (ETA * MASS * abs(s["vz_i"])) for s in last)
    eri = statistics.mean(s["eri"] for s in last)
    return {"R": R, "angle": angle, "vx": vx, "theta": theta, "predicted": predicted, "eri": eri}


async def main(args):
    async with await biped_client.connect(args.url) as c:
        literal = []
        for R in R_LITERAL:  # six runs at a time (a connection may own 16 unfinished runs)
            literal += await asyncio.gather(*(literal_point(c, R, a) for a in ANGLES))
        spec = {"scenario": "steady", "set": {"controller": "regulated", "target_speed": 3.0},
                "duration": 30, "speed_window": 10, "settle_steps": 10,
                "grid": [{"key": "stance_force", "values": [1050 + 50 * i for i in range(15)]}]}
        regulated = await c.sweep(spec)
    print("literal rules: R, touchdown_angle, measured theta_o, vx at touchdown, ERI-predicted vx, ERI")
    for p in literal:
        print(f"  {p['R']:5d} {p['angle']:.2f} {p['theta']:.4f} {p['vx']:.3f} {p['predicted']:.3f} {p['eri']:.3f}")
    print("regulated at 3 m/s: R, mean_vx, theta_o, vz_i, ERI-predicted theta_o, eri_mean")
    rows = []
    for r in regulated.rows:
        R = r["stance_force"]
        pred = ETA * MASS * r["mean_vx"] * r["vz_i"] / (_common.TOUCHDOWN_LENGTH * (R - WEIGHT))
        rows.append((R, r["mean_vx"], r["theta_o"], r["vz_i"], pred, r["eri_mean"]))
        print("  " + " ".join(f"{v:.4g}" for v in rows[-1]))

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    colors = {1200: "tab:green", 1400: "tab:blue", 1600: "tab:purple"}
    for R in R_LITERAL:
        pts = [p for p in literal if p["R"] == R]
        ax[0].plot([p["theta"] for p in pts], [p["vx"] for p in pts], "o-", color=colors[R],
                   label=f"simulated, R = {R} N (ERI {min(p['eri'] for p in pts):.2f}-{max(p['eri'] for p in pts):.2f})")
        ax[0].plot([p["theta"] for p in pts], [p["predicted"] for p in pts], "o--", mfc="none",
                   color=colors[R], label=f"ERI = 1 prediction, R = {R} N")
    ax[0].set_xlabel("touchdown angle θ0 (rad), mean of the last 10 steps")
    ax[0].set_ylabel("forward speed at touchdown $v_x$ (m/s)")
    ax[0].set_title("constant R, literal rules (controller=paper, fixed touchdown_angle)", fontsize=9)
    ax[0].legend(fontsize=7)
    R = [r[0] for r in rows]
    ax[1].plot(R, [r[2] for r in rows], "o-", color="tab:blue", label="simulated θ0 holding 3 m/s")
    ax[1].plot(R, [r[4] for r in rows], "o--", mfc="none", color="tab:red",
               label="ERI = 1 prediction from measured $v_x$, $v_z$")
    ax[1].set_xlabel("stance force R (N)")
    ax[1].set_ylabel("touchdown angle θ0 (rad)")
    ax[1].set_title("constant speed 3 m/s (controller=regulated, target_speed=3)", fontsize=9)
    ax[1].legend(fontsize=8)
    fig.suptitle("Equilibrium Running Index relations (Figs. 6-8): faster needs a larger leg angle at "
                 "constant R; more force needs a smaller one at constant speed", fontsize=10)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "eri_relations.png").parse_args()))
