"""Frames and rotations of ICD section 1 (see ``docs/physics.md`` section 1).

Shaft frame S (non-rotating): ``z_S`` up the shaft, ``x_S`` aft, ``y_S`` starboard.
Rotating frame R of blade k: ``x_R`` radial, ``z_R = z_S``, ``y_R`` leading.
Blade frame B: reached from R by lag ``zeta`` about ``-z``, flap ``beta`` about ``-y``,
feathering ``theta`` about the new ``+x``::

    R_B = Rz(-zeta) · Ry(-beta) · Rx(theta)                 (physics.md eq. 1.1)

All functions are vectorised over leading array dimensions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[Any]  # float64 arrays; dtype left to numpy


def rot_x(a_rad: ArrayLike) -> Array:
    """Right-handed elementary rotation about x, shape ``(..., 3, 3)``."""
    a = np.asarray(a_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)]
    return np.stack(rows, -2)


def rot_y(a_rad: ArrayLike) -> Array:
    """Right-handed elementary rotation about y, shape ``(..., 3, 3)``."""
    a = np.asarray(a_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)]
    return np.stack(rows, -2)


def rot_z(a_rad: ArrayLike) -> Array:
    """Right-handed elementary rotation about z, shape ``(..., 3, 3)``."""
    a = np.asarray(a_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    rows = [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)]
    return np.stack(rows, -2)


def blade_rotation(beta_rad: ArrayLike, zeta_rad: ArrayLike, theta_rad: ArrayLike) -> Array:
    """``R_B`` of ICD section 1: columns are ``x_B, y_B, z_B`` in R axes.

    Parameters
    ----------
    beta_rad, zeta_rad, theta_rad : array_like, broadcastable, shape (...)
        Flap (tip up), lag (swept back) and feathering (leading edge up).

    Returns
    -------
    R_B : ndarray, shape (..., 3, 3)
        ``R_B = Rz(-zeta) · Ry(-beta) · Rx(theta)`` (physics.md eq. 1.1).
    """
    b, z, t = np.broadcast_arrays(
        np.asarray(beta_rad, float), np.asarray(zeta_rad, float), np.asarray(theta_rad, float)
    )
    # R_B = Rz(-zeta) Ry(-beta) Rx(theta)                          (eq. 1.1)
    return rot_z(-z) @ rot_y(-b) @ rot_x(t)


def shaft_to_rotating(psi_k_rad: ArrayLike) -> Array:
    """Rotation taking S components to R components of blade k, shape ``(..., 3, 3)``.

    ``x_R = (cos psi_k, sin psi_k, 0)`` in S, so ``v_R = Rz(psi_k)^T v_S`` (physics.md eq. 1.2).
    """
    return np.swapaxes(rot_z(psi_k_rad), -1, -2)


def blade_azimuth(psi_rad: ArrayLike, k: int, n_blades: int) -> Array:
    """Azimuth of blade ``k`` (1-based): ``psi_k = psi + (k-1)·2π/N`` (ICD section 1)."""
    return np.asarray(psi_rad, float) + (k - 1) * 2.0 * np.pi / n_blades
