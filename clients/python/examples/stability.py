#!/usr/bin/python3
"""Stability of the periodic gait over R (Section VI.C's ±25 %, docs/stability.md): one orbit
sweep on the server finds, for each stance force R, the fixed point of the stride map at the
flight apex and its Floquet multipliers, with the literal rules and with the regulator. Prints
the table and plots the orbit's speed and its largest |multiplier| against R, and the path of
the two leading multipliers in the unit circle as R grows."""
import asyncio

import _common
import matplotlib.pyplot as plt
import numpy as np

import biped_client

R_VALUES = [1050 + 25 * i for i in range(29)]  # 1050 ... 1750 N


async def main(args):
    spec = {"scenario": "steady", "analysis": "orbit", "warmup": 40,
            "grid": [{"key": "controller", "values": ["paper", "regulated"]},
                     {"key": "stance_force", "values": R_VALUES}]}
    async with await biped_client.connect(args.url) as c:
        table = await c.sweep(spec, on_progress=lambda d, t: print(f"\r{d}/{t} orbits", end="", flush=True))
    print(f"\r{table.done}/{table.total} orbits in {table.wall_s:.1f} s on the server")
    cols = ["controller", "stance_force", "converged", "speed", "eri_min", "eri_max", "max_abs_multiplier",
            "stable", "m1_re", "m1_im"]
    print("  ".join(f"{c:>18}" for c in cols))
    for r in table.rows:
        print("  ".join(f"{r[c]:>18.5g}" if isinstance(r[c], float) else f"{str(r[c]):>18}" for c in cols))

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    for controller, color, label in [("paper", "tab:orange", "literal rules (controller=paper)"),
                                     ("regulated", "tab:blue", "regulated (target 3 m/s)")]:
        rows = [r for r in table.rows if r["controller"] == controller and r["converged"]]
        R = np.array([r["stance_force"] for r in rows])
        stable = np.array([bool(r["stable"]) for r in rows])
        speed = np.array([r["speed"] for r in rows])
        mmax = np.array([r["max_abs_multiplier"] for r in rows])
        for a, y in [(ax[0], speed), (ax[1], mmax)]:
            a.plot(R, y, "-", color=color, lw=1, label=label)
            a.plot(R[stable], y[stable], "o", color=color, ms=4)
            a.plot(R[~stable], y[~stable], "o", mfc="white", color=color, ms=4)
        for k in (1, 2):
            re = [r[f"m{k}_re"] for r in rows]
            im = [r[f"m{k}_im"] for r in rows]
            ax[2].scatter(re, im, c=R, cmap="viridis", marker="o" if controller == "regulated" else "s", s=14,
                          vmin=R_VALUES[0], vmax=R_VALUES[-1],
                          label=f"{label}: leading multipliers" if k == 1 else None)
    ax[0].set_ylabel("speed of the periodic gait (m/s)")
    ax[1].set_ylabel("largest |Floquet multiplier|")
    ax[1].axhline(1.0, color="k", lw=0.6, ls="--")
    for a in ax[:2]:
        a.axvline(1400, color="k", lw=0.6, ls=":")
        a.set_xlabel("stance force R (N)")
        a.legend(fontsize=8)
    circle = np.linspace(0, 2 * np.pi, 200)
    ax[2].plot(np.cos(circle), np.sin(circle), "k-", lw=0.6)
    ax[2].set_aspect("equal")
    ax[2].set_xlim(-1.5, 1.5)
    ax[2].set_ylim(-1.1, 1.1)
    ax[2].set_xlabel("Re")
    ax[2].set_ylabel("Im")
    ax[2].legend(fontsize=7, loc="lower left")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(R_VALUES[0], R_VALUES[-1]))
    fig.colorbar(sm, ax=ax[2], label="R (N)")
    fig.suptitle("The periodic gait over R = 1400 N ± 25 %: filled = stable (every multiplier inside the unit "
                 "circle), open = unstable", fontsize=10)
    fig.tight_layout()
    _common.save(fig, args.out)


if __name__ == "__main__":
    asyncio.run(main(_common.options(__doc__, "stability.png").parse_args()))
