"""Flight scenarios for the simulator: control and rotor-response schedules on a knot grid.

A scenario is a set of smooth schedules of the rotor's multi-blade coefficients (flap,
lag and feathering harmonics), rotor speed and hub specific-force parameters, plus the
manoeuvre events. ``docs/physics.md`` section 4 gives the model; ``docs/simulator.md``
gives the numbers. Sizes follow ``shared/physics-checklist.md``: β ≈ 0.06 ± 0.03 rad at
1/rev, ζ ≈ 0.02 ± 0.005 rad, θ ≈ 0.17–0.35 rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.errors import InputError
from rascal_reduce.sim.signals import band_limited_noise, pulse, smoothstep

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

SCENARIOS = ("nominal", "maneuver", "faults", "hover", "pullup", "edge")

#: the top of the hangar fixture's feathering range in the ``pullup`` scenario, rad: a
#: hangar run that does not cover the whole flight (docs/simulator.md)
PULLUP_HANGAR_THETA_MAX_RAD = 0.35

#: knot spacing of the smooth schedules, s
KNOT_DT_S = 0.02

#: lag regressive mode in the rotating frame, per rev (UH-60 lag frequency ≈ 0.27/rev)
LAG_MODE_PER_REV = 0.27
#: its decay time constant, s (lightly damped: about 3 % of critical)
LAG_MODE_DECAY_S = 4.0


@dataclass(frozen=True)
class Profile:
    """The schedules of one simulated flight, as values on the knot grid.

    Attributes
    ----------
    t_knots_s : ndarray, shape (m,)
        Knot times, s from the flight start.
    coeffs : dict of str to ndarray, shape (m,)
        Multi-blade coefficients (``beta_0``, ``beta_1c``, …, ``zeta_2s``, ``theta_0``,
        ``theta_1c``, ``theta_1s``), the lag-mode envelope ``lag_mode``, rotor speed
        ``omega`` (rad/s), and hub parameters ``nz`` (load factor), ``tilt`` (rad),
        ``bank`` (rad), ``fx_extra`` (m/s²), ``mu`` (advance ratio, for sizes).
    events_s : dict of str to float
        Manoeuvre start times.
    """

    scenario: str
    duration_s: float
    t_knots_s: Array
    coeffs: dict[str, Array]
    events_s: dict[str, float] = field(default_factory=dict)


def _decaying_burst(t: Array, start_s: float, rise_s: float, decay_s: float) -> Array:
    """Smooth rise at ``start_s`` then exponential decay (a lightly damped mode's envelope)."""
    s = smoothstep(t, start_s, rise_s)
    return s * np.exp(-np.clip(t - start_s, 0.0, None) / decay_s)


def make_profile(scenario: str, duration_s: float, rng: np.random.Generator,
                 omega0_rad_s: float = 27.0) -> Profile:
    """Build the schedules of ``scenario`` over ``duration_s`` seconds.

    * ``nominal`` and ``faults``: hover, then a transition to forward flight (μ → 0.3).
    * ``maneuver``: forward flight at μ = 0.25 with a pull-up (load factor 1.8, collective
      up, rotor droop 2 %) at 30 % of the flight and a lateral-cyclic doublet at 65 %.
    * ``hover``: a quiet hover throughout: light turbulence, a still lag.
    * ``pullup``: violent: forward flight at μ = 0.25, then at 40 % a hard pull-up (load
      factor 2.2, collective up 0.12 rad, rotor droop 3 %) whose feathering leaves the
      hangar grid (``PULLUP_HANGAR_THETA_MAX_RAD``), and a sharp lateral doublet at 70 %.
    * ``edge``: a sustained climb at high collective in forward flight (μ = 0.25): every
      revolution's feathering passes the same short hangar grid and its margin, so the
      lasers' availability changes four times a revolution, the whole flight through.

    About 90 lines, on purpose: one branch per scenario, each a short table of schedule
    breakpoints; split apart, a scenario's numbers would no longer read together.
    """
    if scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {scenario!r} (expected one of {', '.join(SCENARIOS)})")
    D = float(duration_s)
    if not D >= 5.0:
        raise InputError(f"--duration must be at least 5 s, got {duration_s}")
    m = int(np.ceil(D / KNOT_DT_S)) + 40
    t = (np.arange(m) - 20) * KNOT_DT_S  # 0.4 s of margin each side for smooth ends
    events: dict[str, float] = {}
    zero = np.zeros_like(t)
    quiet = scenario == "hover"
    if scenario in ("maneuver", "pullup"):
        violent = scenario == "pullup"
        mu = zero + 0.25
        nz = zero + 1.0
        d_theta0 = zero.copy()
        d_theta1s = zero.copy()
        d_theta1c = zero.copy()
        droop = zero.copy()
        lag_mode = zero.copy()
        t_p = (0.40 if violent else 0.30) * D
        t_d = (0.70 if violent else 0.65) * D
        events = {"pull_up": t_p, "doublet": t_d}
        nz += (1.2 if violent else 0.8) * pulse(t, t_p, 1.0, 2.0)
        d_theta0 += (0.12 if violent else 0.045) * pulse(t, t_p - 0.2, 0.8, 2.2)
        d_theta1s += 0.03 * pulse(t, t_p - 0.3, 0.8, 1.5)
        droop += (0.03 if violent else 0.02) * pulse(t, t_p + 0.5, 1.2, 1.5)
        d_theta1c += (0.045 if violent else 0.03) * (
            pulse(t, t_d, 0.25 if violent else 0.4, 0.6)
            - pulse(t, t_d + 1.4, 0.25 if violent else 0.4, 0.6))
        lag_mode += 0.0035 * _decaying_burst(t, t_p + 0.3, 0.6, LAG_MODE_DECAY_S)
        lag_mode += 0.0025 * _decaying_burst(t, t_d + 0.2, 0.4, LAG_MODE_DECAY_S)
        bank = 0.12 * (pulse(t, t_d + 0.3, 0.6, 0.6) - pulse(t, t_d + 1.7, 0.6, 0.6))
        pitch_up = 0.08 * pulse(t, t_p, 1.2, 2.0)
    elif scenario == "edge":
        # a sustained climb at high collective: every revolution's feathering passes the
        # hangar grid's top and its margin (PULLUP_HANGAR_THETA_MAX_RAD), so the lasers'
        # availability changes four times a revolution for the whole flight
        mu = zero + 0.25
        nz = zero + 1.1
        d_theta0 = zero + 0.13
        d_theta1s = d_theta1c = droop = zero
        lag_mode = zero.copy()
        bank = zero
        pitch_up = zero + 0.03
    elif quiet:
        mu = zero.copy()
        nz = zero + 1.0
        d_theta0 = d_theta1s = d_theta1c = droop = zero
        lag_mode = zero.copy()
        bank = zero
        pitch_up = zero
    else:
        t_tr = 0.2 * D
        events = {"transition": t_tr}
        mu = 0.3 * smoothstep(t, t_tr, 0.3 * D)
        nz = zero + 1.0
        d_theta0 = d_theta1s = d_theta1c = droop = zero
        lag_mode = zero.copy()
        bank = zero
        pitch_up = zero
    x = mu / 0.3
    gust = (0.12 if quiet else 0.3) + x  # turbulence grows with speed
    turb = {name: band_limited_noise(t, rng, sigma=s, corner_hz=1.5)
            for name, s in (("beta_0", 0.0012), ("beta_1c", 0.0015), ("beta_1s", 0.0015),
                            ("zeta_0", 0.0004), ("theta_0", 0.0008), ("theta_1c", 0.0006),
                            ("theta_1s", 0.0006), ("lag_mode", 0.0004), ("omega", 0.0015))}
    theta_0 = 0.17 + 0.04 * x + d_theta0 + gust * turb["theta_0"]
    theta_1c = 0.01 + 0.03 * mu + d_theta1c + gust * turb["theta_1c"]
    theta_1s = -0.30 * mu + d_theta1s + gust * turb["theta_1s"]
    coeffs = {
        "mu": mu,
        "theta_0": theta_0,
        "theta_1c": theta_1c,
        "theta_1s": theta_1s,
        "beta_0": 0.060 - 0.010 * x + 0.25 * d_theta0 + 0.012 * (nz - 1.0)
        + gust * turb["beta_0"],
        "beta_1c": 0.004 + 0.10 * mu - 0.4 * d_theta1s + gust * turb["beta_1c"],
        "beta_1s": 0.002 - 0.05 * mu + 0.5 * d_theta1c + gust * turb["beta_1s"],
        "beta_2c": 0.010 * mu,
        "beta_2s": -0.006 * mu,
        # a little rigid 3/rev flapping, above the prefilter: the estimator cannot follow it
        # (about 1.5 % of β̈, as 3Ω² makes a small angle large there)
        "beta_3c": 0.000005 + 0.0001 * mu,
        "beta_3s": -0.000004 + 0.00008 * mu,
        "zeta_0": 0.018 + 0.010 * x + 0.004 * (nz - 1.0) + gust * turb["zeta_0"],
        "zeta_1c": 0.0003 + 0.012 * mu,
        "zeta_1s": -0.0002 - 0.008 * mu,
        "zeta_2c": 0.002 * mu,
        "zeta_2s": 0.001 * mu,
        "lag_mode": lag_mode + gust * turb["lag_mode"],
        "omega": omega0_rad_s * (1.0 + turb["omega"] - droop),
        "nz": nz,
        "tilt": 0.035 - 0.10 * mu + pitch_up,
        "bank": bank,
        "fx_extra": -0.4 * (smoothstep(t, 0.2 * D, 0.15 * D) - smoothstep(t, 0.35 * D, 0.15 * D))
        * (scenario in ("nominal", "faults")),
    }
    return Profile(scenario, D, t, coeffs, events)
