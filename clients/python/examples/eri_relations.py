#!/usr/bin/python3
"""The ERI relations of Figs. 6-8 through the service. The Equilibrium Running Index
e = η m vx vz / (l0 θ0 (R − m g)) is 1 at equilibrium (eq. 11), so it predicts
  * at constant R, larger touchdown angles θ0 for higher speeds: vx = l0 θ0 (R − m g) / (η m vz);
  * at constant speed, smaller touchdown angles for larger R: θ0 = η m vx vz / (l0 (R − m g)).

Both panels use the literal rules (controller=paper) with fixed touchdown_angle values: 40 s
runs for five R and six angles, 30 runs on the server (a run that falls is left out). The speed such a gait reaches is an
outcome of the dynamics, not of a regulator (the regulated controller is not used here: it holds
θ0 near its nominal value and trades hop height instead, which hides the relation). Each point is
the mean over a run's last 10 touchdowns, read from the run's summary download.
Left: touchdown speed against θ0 at constant R, with (hollow) the speed the ERI predicts from the
same steps' θ0, vz and l0.
Right: at constant speed, θ0 against R, interpolated along each constant-R curve of the left
panel, with the θ0 the ERI predicts from the interpolated vz."""
import asyncio
import json
import statistics

import _common
import matplotlib.pyplot as plt

import biped_client
from _common import ETA, MASS, WEIGHT

R_LITERAL = [1200, 1300, 1400, 1500, 1600]
ANGLES = [0.20, 0.24, 0.28, 0.32, 0.36, 0.40]
SPEEDS = [5.5, 6.0, 6.5]
LAST_STEPS = 10


async def literal_point(c, R, angle):
    run = await c.create_run("steady", {"controller": "paper", "stance_force": R, "touchdown_angle": angle},
                             duration=40, pacing="afap")
    while (await c.get_run(run.run_id)).status == biped_client.pb.RUN_STATUS_RUNNING:
        await asyncio.sleep(0.1)
    summary = json.loads(await c.download(run.run_id, "summary"))
    if summary["outcome"] != "running":
        print(f"  R = {R} N, touchdown_angle {angle}: {summary['outcome']} ({summary['fall_reason']}), left out")
        return None
    steps = summary["steps"]
    last = [s for s in steps if s["t_contact"] is not None][-LAST_STEPS:]
    vx = statistics.mean(s["vx_i"] for s in last)
    theta = statistics.mean(s["theta_o"] for s in last)
    predicted = statistics.mean(s["l_o"] * s["theta_o"] * (R - WEIGHT) / (ETA * MASS * abs(s["vz_i"])) for s in last)
    eri = statistics.mean(s["eri"] for s in last)
    vz = statistics.mean(abs(s["vz_i"]) for s in last)
    l0 = statistics.mean(s["l_o"] for s in last)
    return {"R": R, "angle": angle, "vx": vx, "theta": theta, "predicted": predicted, "eri": eri,
            "vz": vz, "l0": l0}


def at_speed(points, v):
    """θ0, vz and l0 where the constant-R curve (rising part) passes speed v, or None."""
    pts = sorted(points, key=lambda p: p["theta"])
    top = max(range(len(pts)), key=lambda i: pts[i]["vx"])
    pts = pts[:top + 1]
    for a, b in zip(pts, pts[1:]):
        if a["vx"] <= v <= b["vx"]:
            w = (v - a["vx"]) / (b["vx"] - a["vx"])
            return {k: a[k] + w * (b[k] - a[k]) for k in ("theta", "vz", "l0")}
    return None


async def main(args):
    async with await biped_client.connect(args.url) as c:
        literal = []
        for R in R_LITERAL:  # six runs at a time (a connection may own 16 unfinished runs)
            literal += await asyncio.gather(*(literal_point(c, R, a) for a in ANGLES))
    literal = [p for p in literal if p is not None]
    print("R, touchdown_angle, measured theta_o, vx at touchdown, ERI-predicted vx, ERI")
    for p in literal:
        print(f"  {p['R']:5d} {p['angle']:.2f} {p['theta']:.4f} {p['vx']:.3f} {p['predicted']:.3f} {p['eri']:.3f}")

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    cmap = plt.get_cmap("viridis")
    colors = {R: cmap(i / (len(R_LITERAL) - 1) * 0.9) for i, R in enumerate(R_LITERAL)}
    for R in R_LITERAL:
        pts = [p for p in literal if p["R"] == R]
        ax[0].plot([p["theta"] for p in pts], [p["vx"] for p in pts], "o-", color=colors[R], ms=4,
                   label=f"R = {R} N (ERI {min(p['eri'] for p in pts):.2f}-{max(p['eri'] for p in pts):.2f})")
        ax[0].plot([p["theta"] for p in pts], [p["predicted"] for p in pts], "o--", mfc="none", ms=4,
                   color=colors[R])
    ax[0].plot([], [], "ko-", ms=4, label="simulated")
    ax[0].plot([], [], "ko--", mfc="none", ms=4, label="ERI = 1 prediction")
    ax[0].set_xlabel("touchdown angle θ0 (rad), mean of the last 10 steps")
    ax[0].set_ylabel("forward speed at touchdown $v_x$ (m/s)")
    ax[0].set_title("constant R: speed against touchdown angle", fontsize=9)
    ax[0].legend(fontsize=7)
    print("constant speed: v, R, interpolated theta_o, ERI-predicted theta_o")
    for i, v in enumerate(SPEEDS):
        color = plt.get_cmap("plasma")(0.15 + 0.3 * i)
        rows = []
        for R in R_LITERAL:
            hit = at_speed([p for p in literal if p["R"] == R], v)
            if hit:
                pred = ETA * MASS * v * hit["vz"] / (hit["l0"] * (R - WEIGHT))
                rows.append((R, hit["theta"], pred))
                print(f"  {v:.1f} {R:5d} {hit['theta']:.4f} {pred:.4f}")
        if rows:
            ax[1].plot([r[0] for r in rows], [r[1] for r in rows], "o-", color=color, label=f"simulated, {v} m/s")
            ax[1].plot([r[0] for r in rows], [r[2] for r in rows], "o--", mfc="none", color=color,
                       label=f"ERI = 1 prediction, {v} m/s")
    ax[1].set_xlabel("stance force R (N)")
    ax[1].set_ylabel("touchdown angle θ0 (rad)")
    ax[1].set_title("constant speed: touchdown angle against R (interpolated between runs)", fontsize=9)
    ax[1].legend(fontsize=7)
    fig.suptitle("ERI relations (Figs. 6-8), literal rules (controller=paper, fixed touchdown_angle): "
                 "faster needs a larger leg angle at constant R; more force a smaller one at constant speed",
                 fontsize=9)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "eri_relations.png").parse_args()))
