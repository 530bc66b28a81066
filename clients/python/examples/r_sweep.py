#!/usr/bin/python3
"""Robustness to R (Section VI.C): the steady run for a stance force R from 1050 to 1750 N
(1400 N ± 25 %), with the literal rules and with the regulator, as one sweep on the server.
Prints the table and plots the settled speed (mean over the last 10 s of 30 s) and the ERI
against R."""
import asyncio

import _common
import matplotlib.pyplot as plt

import biped_client

R_VALUES = [1050 + 50 * i for i in range(15)]  # 1050 ... 1750 N


async def main(args):
    spec = {"scenario": "steady", "duration": 30, "speed_window": 10, "settle_steps": 10,
            "grid": [{"key": "controller", "values": ["paper", "regulated"]},
                     {"key": "stance_force", "values": R_VALUES}]}
    async with await biped_client.connect(args.url) as c:
        table = await c.sweep(spec, on_progress=lambda d, t: print(f"\r{d}/{t} points", end="", flush=True))
    print(f"\r{table.done}/{table.total} points in {table.wall_s:.1f} s on the server")
    cols = ["index", "controller", "stance_force", "outcome", "mean_vx", "eri_mean", "eri_sd",
            "theta_o", "step_period", "max_grf_leg_angle"]
    print("  ".join(f"{c:>17}" for c in cols))
    for r in table.rows:
        print("  ".join(f"{r[c]:>17.4g}" if isinstance(r[c], float) else f"{str(r[c]):>17}" for c in cols))

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for controller, color, label in [("paper", "tab:orange", "literal rules (controller=paper)"),
                                     ("regulated", "tab:blue", "regulated (target 3 m/s)")]:
        rows = [r for r in table.rows if r["controller"] == controller]
        R = [r["stance_force"] for r in rows]
        fell = [r for r in rows if r["outcome"] == "fell"]
        ax[0].plot(R, [r["mean_vx"] for r in rows], "o-", color=color, label=label)
        if fell:
            ax[0].plot([r["stance_force"] for r in fell], [r["mean_vx"] for r in fell], "x", color="red",
                       ms=10, label="fell")
        ax[1].errorbar(R, [r["eri_mean"] for r in rows], yerr=[r["eri_sd"] for r in rows], fmt="o-",
                       color=color, capsize=3, label=label)
    for a in ax:
        a.axvspan(1050, 1750, color="0.93", zorder=-1)
        a.axvline(1400, color="k", lw=0.6, ls=":")
        a.set_xlabel("stance force R (N)")
        a.legend(fontsize=8)
    ax[0].set_ylabel("settled speed: mean $v_x$ over the last 10 s (m/s)")
    ax[1].set_ylabel("ERI after the 10th step (mean ± sd)")
    ax[1].axhline(1.0, color="k", lw=0.6, ls="--")
    fell = sum(r["outcome"] == "fell" for r in table.rows)
    fig.suptitle("R over 1400 N ± 25 % (Section VI.C): 30 s steady runs, "
                 + ("every run stays up" if fell == 0 else f"{fell} of {len(table.rows)} runs fell"), fontsize=10)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "r_sweep.png").parse_args()))
