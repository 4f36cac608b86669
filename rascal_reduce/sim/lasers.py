"""The simulator's model of RASCAL's three laser distance transducers per hub arm.

ICD section 2: each laser is fixed to the hub arm (frame R: it turns with the hub but does
not flap, lag or feather) and measures the distance along its beam to a target plane on
the blade root or the pitch horn (fixed in frame B). The equations and the nominal
geometry are in ``docs/lasers.md``; the distance is physics.md eq. 3.1::

    d_i = n_R · (h + R_B q_i − o_i) / (n_R · u_i),     n_R = R_B n_i,   h = (e, 0, 0)

with ``R_B = Rz(-zeta) · Ry(-beta) · Rx(theta)`` (ICD section 1, physics.md eq. 1.1).

The map (beta, zeta, theta) -> (d1, d2, d3) is smooth, non-linear and coupled: no single
laser is "the flap laser". :func:`invert_distances` inverts it exactly (Newton), as an
oracle for the tests and for the calibration work; the reduction itself calibrates from
hangar data (ICD section 4), never from this geometry.

All functions are vectorised over samples: pure numpy, no Python loop per sample.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rascal_reduce.core.errors import CalibrationError, InputError, RascalWarning
from rascal_reduce.physics.frames import blade_rotation

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

__all__ = [
    "FLIGHT_ENVELOPE",
    "HANGAR_ENVELOPE",
    "JACOBIAN_CONDITION_BOUND",
    "LASER_MAX_M",
    "LASER_MIN_M",
    "MOUNTING_DIRECTION_SIGMA_RAD",
    "MOUNTING_POSITION_SIGMA_M",
    "UH60_HINGE_OFFSET_M",
    "AngleSolution",
    "AngleEnvelope",
    "LaserGeometry",
    "LaserInversionWarning",
    "distance_jacobian",
    "invert_distances",
    "laser_distances",
    "nominal_laser_geometry",
    "rascal_laser_geometry",
]

#: UH-60 flap/lag/feathering bearing radius ``e`` (ICD section 5, ``hinge_offset_m``), m.
UH60_HINGE_OFFSET_M = 0.381
#: ICD section 5 default valid window of a laser reading (``laser_min_m``, ``laser_max_m``), m.
LASER_MIN_M = 0.03
LASER_MAX_M = 0.25
#: 1-sigma per-blade mounting error of each laser origin and target point, per axis, m.
MOUNTING_POSITION_SIGMA_M = 1.0e-3
#: 1-sigma per-blade mounting error of each beam and target normal, per axis, rad (0.2 deg).
MOUNTING_DIRECTION_SIGMA_RAD = math.radians(0.2)
#: Bound on the 2-norm condition number of ``distance_jacobian`` over ``HANGAR_ENVELOPE``
#: for the nominal and per-blade geometries (measured max 2.05; docs/lasers.md table 2).
JACOBIAN_CONDITION_BOUND = 2.5


class AngleEnvelope(NamedTuple):
    """Ranges of the three blade angles, each ``(min, max)`` in rad."""

    beta_rad: tuple[float, float]
    zeta_rad: tuple[float, float]
    theta_rad: tuple[float, float]

    @property
    def lower(self) -> Array:
        """``(beta_min, zeta_min, theta_min)``, rad, shape (3,)."""
        return np.array([self.beta_rad[0], self.zeta_rad[0], self.theta_rad[0]])

    @property
    def upper(self) -> Array:
        """``(beta_max, zeta_max, theta_max)``, rad, shape (3,)."""
        return np.array([self.beta_rad[1], self.zeta_rad[1], self.theta_rad[1]])

    def contains(self, beta_rad: ArrayLike, zeta_rad: ArrayLike, theta_rad: ArrayLike) -> NDArray[
        np.bool_
    ]:
        """Whether each point lies inside the envelope (bounds included), shape (...)."""
        x = np.stack(np.broadcast_arrays(*(np.asarray(a, float) for a in
                                           (beta_rad, zeta_rad, theta_rad))), axis=-1)
        return np.all((x >= self.lower) & (x <= self.upper), axis=-1)


#: Angles met in flight: flap, lag, feathering (rad).
FLIGHT_ENVELOPE = AngleEnvelope((-0.03, 0.15), (-0.02, 0.06), (0.05, 0.45))
#: Angles the hangar fixture sets; it exceeds ``FLIGHT_ENVELOPE`` on every side (rad).
HANGAR_ENVELOPE = AngleEnvelope((-0.06, 0.20), (-0.05, 0.09), (0.0, 0.50))


class AngleSolution(NamedTuple):
    """Blade angles recovered from laser distances, each ndarray of shape (...), rad."""

    beta_rad: Array
    zeta_rad: Array
    theta_rad: Array


class LaserInversionWarning(RascalWarning):
    """Newton inversion of the laser distances did not converge for some samples."""


def _frozen(a: ArrayLike, name: str) -> Array:
    arr = np.array(a, dtype=float)  # a private copy
    if arr.shape != (3, 3):
        raise CalibrationError(f"laser geometry '{name}' has shape {arr.shape}; expected (3, 3)")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"laser geometry '{name}' has non-finite entries: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LaserGeometry:
    """Mounting of the three lasers of one hub arm and their three blade targets.

    Row ``i`` of every array belongs to laser ``i + 1`` (``d1``, ``d2``, ``d3``).

    Attributes
    ----------
    origins_m : ndarray, shape (3, 3)
        Beam origins ``o_i`` in R axes, from the hub centre, m.
    directions : ndarray, shape (3, 3)
        Unit beam directions ``u_i`` in R axes.
    target_points_m : ndarray, shape (3, 3)
        A point ``q_i`` of each target plane in B axes, from the hinge ``(e, 0, 0)``, m.
    target_normals : ndarray, shape (3, 3)
        Unit normals ``n_i`` of the target planes in B axes (facing the laser).
    hinge_offset_m : float
        Hinge (bearing) radius ``e``, m.
    """

    origins_m: Array
    directions: Array
    target_points_m: Array
    target_normals: Array
    hinge_offset_m: float = UH60_HINGE_OFFSET_M

    def __post_init__(self) -> None:
        for name in ("origins_m", "directions", "target_points_m", "target_normals"):
            object.__setattr__(self, name, _frozen(getattr(self, name), name))
        for name in ("directions", "target_normals"):
            norms = np.linalg.norm(getattr(self, name), axis=1)
            if np.any(np.abs(norms - 1.0) > 1e-9):
                raise CalibrationError(
                    f"laser geometry '{name}' rows have norms {norms.tolist()}; expected unit "
                    "vectors")
        e = float(self.hinge_offset_m)
        if not (math.isfinite(e) and e >= 0.0):
            raise CalibrationError(f"hinge_offset_m = {e}; expected a finite value >= 0 m")
        object.__setattr__(self, "hinge_offset_m", e)

    @property
    def hinge_m(self) -> Array:
        """Hinge position ``h = (e, 0, 0)`` in R axes, m, shape (3,)."""
        return np.array([self.hinge_offset_m, 0.0, 0.0])


def _unit(*v: float) -> Array:
    a = np.array(v, dtype=float)
    return a / np.linalg.norm(a)


# Nominal RASCAL-like mounting (docs/lasers.md, table 1). Targets relative to the hinge
# in B axes; beam directions in R axes. At zero angles (R_B = I) beam i hits h + q_i.
_NOMINAL_TARGET_POINTS_M = np.array([
    [0.191, -0.013, -0.110],  # d1: pad under the cuff, outboard of the bearing
    [0.175, -0.099, 0.060],   # d2: trailing-side face of the cuff
    [0.080, 0.220, -0.080],   # d3: underside of the pitch horn, leading-edge side
])
_NOMINAL_TARGET_NORMALS = np.array([
    _unit(-0.55, -0.21, -0.81),  # faces down and inboard, towards the hub arm
    _unit(-0.56, -0.82, -0.09),  # faces aft (trailing) and inboard
    _unit(0.54, 0.07, -0.84),    # faces down and outboard
])
_NOMINAL_DIRECTIONS = np.array([
    _unit(0.56, -0.05, 0.82),    # up and outboard
    _unit(0.49, 0.76, 0.42),     # forward (leading), outboard and up
    _unit(-0.54, -0.31, 0.79),   # up and inboard
])
#: distance d_i at zero angles: the origin sits this far back along the beam from h + q_i
_NOMINAL_STANDOFF_M = np.array([0.128, 0.141, 0.076])


def nominal_laser_geometry(hinge_offset_m: float = UH60_HINGE_OFFSET_M) -> LaserGeometry:
    """The nominal mounting of docs/lasers.md table 1 (the same on every hub arm).

    Parameters
    ----------
    hinge_offset_m : float
        Bearing radius ``e``, m. The lasers and targets are placed relative to the hinge,
        so the geometry moves with it.

    Returns
    -------
    LaserGeometry
    """
    h = np.array([hinge_offset_m, 0.0, 0.0])
    return LaserGeometry(
        # o_i = h + q_i − d0_i u_i
        origins_m=h + _NOMINAL_TARGET_POINTS_M - _NOMINAL_STANDOFF_M[:, None] * _NOMINAL_DIRECTIONS,
        directions=_NOMINAL_DIRECTIONS,
        target_points_m=_NOMINAL_TARGET_POINTS_M,
        target_normals=_NOMINAL_TARGET_NORMALS,
        hinge_offset_m=hinge_offset_m,
    )


def _rotate_small(v: Array, w_rad: Array) -> Array:
    """Rotate rows of ``v`` (n, 3) by rotation vectors ``w_rad`` (n, 3) (Rodrigues)."""
    a = np.linalg.norm(w_rad, axis=1, keepdims=True)
    k = np.divide(w_rad, a, out=np.zeros_like(w_rad), where=a > 0)
    kv = np.sum(k * v, axis=1, keepdims=True)
    # v' = v cos a + (k × v) sin a + k (k·v)(1 − cos a)
    out = v * np.cos(a) + np.cross(k, v) * np.sin(a) + k * kv * (1.0 - np.cos(a))
    return out / np.linalg.norm(out, axis=1, keepdims=True)


# Salt of the per-blade mounting streams, so that seed 0 here is not seed 0 elsewhere.
_MOUNTING_SALT = 0x1A5E2


def rascal_laser_geometry(blade: int, *, seed: int = 0) -> LaserGeometry:
    """The laser mounting of one hub arm: the nominal geometry with its mounting errors.

    Every origin and target point is moved by ``N(0, MOUNTING_POSITION_SIGMA_M)`` per
    axis, and every beam and target normal turned by a rotation vector of
    ``N(0, MOUNTING_DIRECTION_SIGMA_RAD)`` per axis. The draw is deterministic: it depends
    only on ``blade`` and ``seed``.

    Parameters
    ----------
    blade : int
        Blade (hub arm) number, 1-based (ICD section 1).
    seed : int
        Mounting seed (an aircraft, not a flight, property), >= 0.

    Returns
    -------
    LaserGeometry
    """
    if isinstance(blade, bool) or not isinstance(blade, (int, np.integer)) or blade < 1:
        raise InputError(f"blade = {blade!r}; expected an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"laser geometry seed = {seed!r}; expected an integer >= 0")
    rng = np.random.default_rng([_MOUNTING_SALT, int(seed), int(blade)])
    g = nominal_laser_geometry()
    sp, sd = MOUNTING_POSITION_SIGMA_M, MOUNTING_DIRECTION_SIGMA_RAD
    return LaserGeometry(
        origins_m=g.origins_m + rng.normal(0.0, sp, (3, 3)),
        directions=_rotate_small(g.directions, rng.normal(0.0, sd, (3, 3))),
        target_points_m=g.target_points_m + rng.normal(0.0, sp, (3, 3)),
        target_normals=_rotate_small(g.target_normals, rng.normal(0.0, sd, (3, 3))),
        hinge_offset_m=g.hinge_offset_m,
    )


def _angles(beta_rad: ArrayLike, zeta_rad: ArrayLike, theta_rad: ArrayLike) -> tuple[
    Array, Array, Array
]:
    b, z, t = np.broadcast_arrays(
        np.asarray(beta_rad, float), np.asarray(zeta_rad, float), np.asarray(theta_rad, float))
    return b, z, t


def _ray_plane(geom: LaserGeometry, R_B: Array) -> tuple[Array, Array, Array, Array]:
    """Return ``n_R``, ``p_R = R_B q``, ``w = h + p_R − o`` (..., 3, 3) and ``n_R·u`` (..., 3)."""
    # n_R = R_B n_i ;  p_R = R_B q_i   (rows: lasers, columns: R axes)
    n_R = np.einsum("...jk,ik->...ij", R_B, geom.target_normals)
    p_R = np.einsum("...jk,ik->...ij", R_B, geom.target_points_m)
    w = geom.hinge_m + p_R - geom.origins_m
    den = np.sum(n_R * geom.directions, axis=-1)
    return n_R, p_R, w, den


def laser_distances(geom: LaserGeometry, beta_rad: ArrayLike, zeta_rad: ArrayLike,
                    theta_rad: ArrayLike) -> Array:
    """Exact laser distances of one hub arm (physics.md eq. 3.1, docs/lasers.md eq. L1).

    Parameters
    ----------
    geom : LaserGeometry
    beta_rad, zeta_rad, theta_rad : array_like, broadcastable, shape (...)
        Flap (tip up), lag (swept back) and feathering (leading edge up), rad.

    Returns
    -------
    d_m : ndarray, shape (..., 3)
        ``d1, d2, d3`` along each beam, m. No window is applied: values outside
        ``[laser_min_m, laser_max_m]`` are the caller's to flag.
    """
    b, z, t = _angles(beta_rad, zeta_rad, theta_rad)
    n_R, _, w, den = _ray_plane(geom, blade_rotation(b, z, t))
    # d_i = n_R·(h + R_B q_i − o_i) / (n_R·u_i)                         (eq. 3.1)
    return np.sum(n_R * w, axis=-1) / den


def _cross_matrix(w: Array) -> Array:
    """``[w]×`` for ``w`` of shape (..., 3): shape (..., 3, 3)."""
    z = np.zeros_like(w[..., 0])
    return np.stack([
        np.stack([z, -w[..., 2], w[..., 1]], -1),
        np.stack([w[..., 2], z, -w[..., 0]], -1),
        np.stack([-w[..., 1], w[..., 0], z], -1),
    ], -2)


def distance_jacobian(geom: LaserGeometry, beta_rad: ArrayLike, zeta_rad: ArrayLike,
                      theta_rad: ArrayLike) -> Array:
    """Analytic Jacobian of :func:`laser_distances` (docs/lasers.md eqs. L2-L3).

    Each partial of ``R_B`` is ``∂R_B/∂α_j = [ω_j]× R_B`` with the rotation axes
    ``ω_beta = −(sin zeta, cos zeta, 0)``, ``ω_zeta = (0, 0, −1)`` and ``ω_theta = x_B``.

    Parameters
    ----------
    geom : LaserGeometry
    beta_rad, zeta_rad, theta_rad : array_like, broadcastable, shape (...)

    Returns
    -------
    J : ndarray, shape (..., 3, 3)
        ``J[..., i, j] = ∂d_i/∂α_j`` with ``α = (beta, zeta, theta)``, m/rad.
    """
    b, z, t = _angles(beta_rad, zeta_rad, theta_rad)
    R_B = blade_rotation(b, z, t)
    n_R, p_R, w, den = _ray_plane(geom, R_B)
    d = np.sum(n_R * w, axis=-1) / den
    zero = np.zeros_like(z)
    # rotation axes of the three angles, R axes, shape (..., 3 angles, 3)
    omega = np.stack([
        np.stack([-np.sin(z), -np.cos(z), zero], -1),
        np.stack([zero, zero, -np.ones_like(z)], -1),
        R_B[..., :, 0],
    ], -2)
    # ∂n_R/∂α_j = ω_j × n_R,  ∂p_R/∂α_j = ω_j × p_R         shapes (..., 3 lasers, 3 angles, 3)
    dn = np.cross(omega[..., None, :, :], n_R[..., :, None, :])
    dp = np.cross(omega[..., None, :, :], p_R[..., :, None, :])
    # ∂N = ∂n_R·w + n_R·∂p_R ;  ∂D = ∂n_R·u ;  ∂d = (∂N − d ∂D) / D         (eq. L3)
    dN = np.sum(dn * w[..., :, None, :], -1) + np.sum(n_R[..., :, None, :] * dp, -1)
    dD = np.sum(dn * geom.directions[:, None, :], -1)
    return (dN - d[..., None] * dD) / den[..., None]


def invert_distances(geom: LaserGeometry, d_m: ArrayLike, *, tol_rad: float = 1e-13,
                     max_iter: int = 30) -> AngleSolution:
    """Angles from three laser distances by vectorised Newton iteration (docs/lasers.md L4).

    The start is the centre of ``HANGAR_ENVELOPE``; every sample iterates
    ``α ← α − J(α)⁻¹ (d(α) − d_m)`` until its step is below ``tol_rad``. Samples with a
    non-finite distance give NaN silently (an invalid reading); samples that do not
    converge give NaN and one :class:`LaserInversionWarning`.

    Parameters
    ----------
    geom : LaserGeometry
    d_m : array_like, shape (..., 3)
        ``d1, d2, d3``, m.
    tol_rad : float
        Convergence threshold on the largest Newton step component, rad.
    max_iter : int
        Maximum number of Newton iterations.

    Returns
    -------
    AngleSolution
        ``beta_rad, zeta_rad, theta_rad``, each shape (...).
    """
    d = np.asarray(d_m, dtype=float)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise InputError(f"laser distances have shape {d.shape}; expected (..., 3)")
    shape = d.shape[:-1]
    d = d.reshape(-1, 3)
    finite = np.all(np.isfinite(d), axis=1)
    x = np.tile(0.5 * (HANGAR_ENVELOPE.lower + HANGAR_ENVELOPE.upper), (d.shape[0], 1))
    active = finite.copy()
    failed = np.zeros_like(finite)
    for _ in range(max_iter):
        if not active.any():
            break
        xa = x[active]
        r = laser_distances(geom, xa[:, 0], xa[:, 1], xa[:, 2]) - d[active]
        J = distance_jacobian(geom, xa[:, 0], xa[:, 1], xa[:, 2])
        # α_{k+1} = α_k − J⁻¹ (d(α_k) − d_m)                                  (eq. L4)
        step = np.linalg.solve(J, r[..., None])[..., 0]
        x[active] = xa - step
        diverged = ~np.all(np.isfinite(step), axis=1)
        done = np.all(np.abs(step) <= tol_rad, axis=1)
        idx = np.flatnonzero(active)
        failed[idx[diverged]] = True
        active[idx[done | diverged]] = False
    failed |= active
    if np.any(failed):
        warnings.warn(LaserInversionWarning(
            f"laser inversion did not converge to {tol_rad:g} rad in {max_iter} iterations for "
            f"{int(failed.sum())} of {d.shape[0]} samples; they are NaN"), stacklevel=2)
    x[~finite | failed] = np.nan
    x = x.reshape(*shape, 3)
    return AngleSolution(x[..., 0], x[..., 1], x[..., 2])
