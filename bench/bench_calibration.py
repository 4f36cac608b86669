"""Held-out accuracy of the laser calibration inside the flight envelope (docs/calibration.md).

Fits orders 2, 3 and auto to the simulator's default hangar run (seed 0). Scores each fit on
4000 fresh points per blade, drawn uniformly inside the flight envelope, with the same
10 µm laser noise, against the fixture angles.
"""

from __future__ import annotations

import numpy as np

from rascal_reduce.physics.calibration import ANGLES, HangarData, apply_calibration, fit_calibration
from rascal_reduce.sim import lasers
from rascal_reduce.sim.hangar import hangar_points

DEG = 180 / np.pi


def run(n: int = 4000) -> dict:
    geoms = {k: lasers.rascal_laser_geometry(k) for k in (1, 2, 3, 4)}
    df = hangar_points(geoms, rng=np.random.default_rng([0, 7]))
    h = HangarData(df["blade"].to_numpy(np.int64), df[["beta_rad", "zeta_rad", "theta_rad"]]
                   .to_numpy(), df[["d1_m", "d2_m", "d3_m"]].to_numpy())
    env = lasers.FLIGHT_ENVELOPE
    rng = np.random.default_rng(99)
    out: dict = {}
    for order in (2, 3, "auto"):
        cal = fit_calibration(h, order=order)
        worst = dict.fromkeys(ANGLES, 0.0)
        orders = set()
        for k, g in geoms.items():
            ang = np.column_stack([rng.uniform(*env.beta_rad, n), rng.uniform(*env.zeta_rad, n),
                                   rng.uniform(*env.theta_rad, n)])
            d = lasers.laser_distances(g, ang[:, 0], ang[:, 1], ang[:, 2])
            d = d + rng.normal(0, 10e-6, d.shape)
            got = apply_calibration(cal.blades[k], d, 0.03, 0.25)
            for i, a in enumerate(ANGLES):
                rms = float(np.sqrt(np.nanmean((getattr(got, a) - ang[:, i]) ** 2)) * DEG)
                worst[a] = max(worst[a], rms)
                orders.add(cal.blades[k].angles[a].order)
        out[str(order)] = {"held_out_rms_deg_worst_blade": worst, "orders": sorted(orders)}
    return out


def format_lines(res: dict) -> list[str]:
    lines = []
    for order, r in res.items():
        w = r["held_out_rms_deg_worst_blade"]
        lines.append(f"order {order:>4} (orders used {r['orders']}): held-out RMS in the flight "
                     f"envelope, worst blade: beta {w['beta']:.4f}, zeta {w['zeta']:.4f}, "
                     f"theta {w['theta']:.4f} deg")
    return lines


if __name__ == "__main__":
    for line in format_lines(run()):
        print(line)
