"""How often an exact σ fails the per-flight calibration bands (docs/estimation.md §12).

A flight's angle error per blade is a constant draw of the calibration surface's error
(σ_surf) plus smoothed white noise (σ_noise); σ = √(σ_surf² + σ_noise²) is exact. The
bands: 90–99 % of samples within ±2σ, median |e|/σ in 0.45–0.9. Seeded.

    python tools/sigma_band.py
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

N_FLIGHTS, N_BLADES, N_SAMPLES = 20_000, 4, 200
CASES = {  # σ_surf, σ_noise in 1e-5 rad, as measured on the acceptance flights
    "a3 zeta": (3.2, 2.2),
    "a3 beta": (3.7, 2.4),
    "a2 zeta": (3.45, 4.4),
}


def band_failures(s_surf: float, s_noise: float, rng: np.random.Generator) -> dict[str, float]:
    """Fractions of flights outside each band."""
    s = float(np.hypot(s_surf, s_noise))
    bias = rng.normal(0.0, s_surf, (N_FLIGHTS, N_BLADES))
    inside = (norm.cdf((2 * s - bias) / s_noise) - norm.cdf((-2 * s - bias) / s_noise)).mean(1)
    noise = rng.normal(0.0, s_noise, (N_FLIGHTS, N_BLADES, N_SAMPLES))
    med = np.median((np.abs(bias[..., None] + noise) / s).reshape(N_FLIGHTS, -1), axis=1)
    med_out = (med < 0.45) | (med > 0.9)
    return {"above 99 %": float(np.mean(inside > 0.99)),
            "below 90 %": float(np.mean(inside < 0.90)),
            "median out": float(np.mean(med_out)),
            "any": float(np.mean((inside > 0.99) | (inside < 0.90) | med_out))}


if __name__ == "__main__":
    gen = np.random.default_rng(1)
    for name, (ss, sn) in CASES.items():
        f = band_failures(ss, sn, gen)
        print(f"{name}: " + ", ".join(f"{k} {v:.2f}" for k, v in f.items()))
