"""The hangar calibration rig: static laser readings at fixture-set blade angles.

ICD section 4. For every blade the fixture is set to a grid of (beta, zeta, theta) that
spans ``HANGAR_ENVELOPE`` (which exceeds the flight envelope on every side) and then to
random points inside it. The CSV records the *set* angles; the blade actually sits at the
set angle plus the fixture's setting error, and the lasers read the exact distances
(physics.md eq. 3.1) at the actual angles plus their own noise (docs/lasers.md section 5)::

    alpha_true = alpha_set + N(0, angle_noise_rad)
    d_m        = d(alpha_true) + N(0, distance_noise_m)

:func:`hangar_points` is pure; :func:`write_hangar_csv` is the I/O edge.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from rascal_reduce.core.errors import CalibrationError, InputError
from rascal_reduce.core.files import atomic_file
from rascal_reduce.sim.lasers import (
    HANGAR_ENVELOPE,
    LASER_MAX_M,
    LASER_MIN_M,
    AngleEnvelope,
    LaserGeometry,
)
from rascal_reduce.sim.lasers import laser_distances as _laser_distances

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

__all__ = [
    "FIXTURE_ANGLE_NOISE_RAD",
    "HANGAR_COLUMNS",
    "HANGAR_LASER_NOISE_M",
    "hangar_points",
    "hangar_setpoints",
    "write_hangar_csv",
]

#: ICD section 4 column order.
HANGAR_COLUMNS = ("blade", "beta_rad", "zeta_rad", "theta_rad", "d1_m", "d2_m", "d3_m")
#: 1-sigma error of the fixture's angle setting, per angle, rad (0.003 deg).
FIXTURE_ANGLE_NOISE_RAD = math.radians(0.003)
#: 1-sigma static laser noise, m (10 µm, as in flight).
HANGAR_LASER_NOISE_M = 10.0e-6
#: printf formats of the CSV: 1e-9 rad and 1 nm resolution, far below the noise.
_FLOAT_FORMAT = "%.9f"


def hangar_setpoints(rng: np.random.Generator, *, n_grid: tuple[int, int, int] = (7, 5, 7),
                     n_random: int = 150, envelope: AngleEnvelope = HANGAR_ENVELOPE) -> Array:
    """Fixture set points of one blade: the full grid, then the random points.

    Parameters
    ----------
    rng : numpy.random.Generator
        Draws the random points.
    n_grid : (int, int, int)
        Grid points per angle (beta, zeta, theta), each >= 2, from min to max inclusive.
    n_random : int
        Extra points drawn uniformly inside ``envelope``, >= 0.
    envelope : AngleEnvelope
        Ranges the fixture covers.

    Returns
    -------
    alpha_set : ndarray, shape (prod(n_grid) + n_random, 3)
        ``(beta, zeta, theta)``, rad; the grid in C order (theta fastest).
    """
    if len(n_grid) != 3 or any(int(n) != n or n < 2 for n in n_grid):
        raise InputError(f"n_grid = {n_grid!r}; expected three integers >= 2")
    if int(n_random) != n_random or n_random < 0:
        raise InputError(f"n_random = {n_random!r}; expected an integer >= 0")
    lo, hi = envelope.lower, envelope.upper
    axes = [np.linspace(lo[j], hi[j], int(n_grid[j])) for j in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    extra = rng.uniform(lo, hi, size=(int(n_random), 3))
    return np.vstack([grid, extra])


def hangar_points(geoms: Mapping[int, LaserGeometry], *, rng: np.random.Generator,
                  n_grid: tuple[int, int, int] = (7, 5, 7), n_random: int = 150,
                  angle_noise_rad: float = FIXTURE_ANGLE_NOISE_RAD,
                  distance_noise_m: float = HANGAR_LASER_NOISE_M,
                  envelope: AngleEnvelope = HANGAR_ENVELOPE,
                  laser_window_m: tuple[float, float] = (LASER_MIN_M, LASER_MAX_M),
                  ) -> pd.DataFrame:
    """Simulate one hangar calibration run (ICD section 4).

    Parameters
    ----------
    geoms : mapping of int to LaserGeometry
        The true laser mounting of each blade (blade number, 1-based).
    rng : numpy.random.Generator
        The only source of randomness; blades are drawn in ascending order.
    n_grid, n_random, envelope
        Set points per blade, see :func:`hangar_setpoints`.
    angle_noise_rad : float
        1-sigma fixture setting error, rad, >= 0.
    distance_noise_m : float
        1-sigma laser noise, m, >= 0.
    laser_window_m : (float, float)
        Valid reading window; a reading outside it means the geometry does not suit the
        envelope and is a :class:`~rascal_reduce.core.errors.CalibrationError`.

    Returns
    -------
    pandas.DataFrame
        Columns ``HANGAR_COLUMNS``; ``prod(n_grid) + n_random`` rows per blade, blades in
        ascending order. ``blade`` is int64, the rest float64 (rad, m).
    """
    if not geoms:
        raise InputError("hangar_points needs at least one blade geometry; got none")
    for name, v in (("angle_noise_rad", angle_noise_rad), ("distance_noise_m", distance_noise_m)):
        if not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"{name} = {v!r}; expected a finite value >= 0")
    frames = []
    for blade in sorted(geoms):
        if isinstance(blade, bool) or not isinstance(blade, (int, np.integer)) or blade < 1:
            raise InputError(f"blade key {blade!r}; expected an integer >= 1")
        alpha_set = hangar_setpoints(rng, n_grid=n_grid, n_random=n_random, envelope=envelope)
        # alpha_true = alpha_set + fixture error ;  d = d(alpha_true) + laser noise
        alpha_true = alpha_set + rng.normal(0.0, angle_noise_rad, alpha_set.shape)
        d_m = _laser_distances(geoms[blade], alpha_true[:, 0], alpha_true[:, 1],
                               alpha_true[:, 2])
        d_m = d_m + rng.normal(0.0, distance_noise_m, d_m.shape)
        lo, hi = laser_window_m
        if np.any(d_m < lo) or np.any(d_m > hi):
            raise CalibrationError(
                f"blade {blade}: hangar laser readings span [{d_m.min():.4f}, {d_m.max():.4f}] m, "
                f"outside the valid window [{lo}, {hi}] m")
        frames.append(pd.DataFrame({
            "blade": np.full(alpha_set.shape[0], int(blade), dtype=np.int64),
            "beta_rad": alpha_set[:, 0], "zeta_rad": alpha_set[:, 1],
            "theta_rad": alpha_set[:, 2],
            "d1_m": d_m[:, 0], "d2_m": d_m[:, 1], "d3_m": d_m[:, 2],
        }))
    return pd.concat(frames, ignore_index=True)


def write_hangar_csv(df: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write a hangar run as the ICD section 4 CSV, atomically.

    The file is written to a temporary file in the same directory and renamed over
    ``path`` (:func:`~rascal_reduce.core.files.atomic_file`), so a reader never sees a
    partial file. Angles and distances are written with 9 decimals (1e-9 rad, 1 nm).

    Parameters
    ----------
    df : pandas.DataFrame
        At least the columns ``HANGAR_COLUMNS``; they are written in that order.
    path : path-like
        Destination; its directory must exist.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    CalibrationError
        ``df`` lacks a column, or has a non-integer blade number.
    OutputWriteError
        The file cannot be written; nothing is left behind.
    """
    missing = [c for c in HANGAR_COLUMNS if c not in df.columns]
    if missing:
        raise CalibrationError(f"hangar table lacks columns {missing}; expected {HANGAR_COLUMNS}")
    out = df.loc[:, list(HANGAR_COLUMNS)].copy()
    blade = out["blade"].to_numpy()
    if blade.size and not np.array_equal(blade, np.round(blade)):
        raise CalibrationError("hangar column 'blade' has non-integer values; expected 1..N")
    out["blade"] = blade.astype(np.int64)
    dest = Path(path)
    with atomic_file(dest, overwrite=True, mode="w", encoding="utf-8", newline="") as f:
        out.to_csv(f, index=False, float_format=_FLOAT_FORMAT, lineterminator="\n")
    return dest
