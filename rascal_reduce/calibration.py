"""Laser calibration equations: fit, check, store and apply (``docs/calibration.md``).

Per blade and per angle (β, ζ, θ), the calibration is a least-squares polynomial of total
degree ``order`` in the standardised distances ``z_j = (d_j − mean_j) / scale_j``::

    angle = Σ_m c_m · z1^i_m · z2^j_m · z3^k_m,      i_m + j_m + k_m ≤ order      (cal. 1)

Order 2 is the seed paper's full quadratic surface (10 terms). Order ``auto`` chooses 2, 3
or 4 per blade and per angle by k-fold cross-validation: the lowest order whose
cross-validated RMS is within one standard error of the best (the one-standard-error rule).
An order is only considered if every training fold has at least three points per term.

Everything here is pure: the CSV and TOML readers and writers are the I/O edges.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import logging
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations_with_replacement
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from .arrays import rows_all
from .errors import CalibrationError, RascalWarning

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
log = logging.getLogger(__name__)

FORMAT_VERSION = 1
ANGLES = ("beta", "zeta", "theta")
HANGAR_COLUMNS = ("blade", "beta_rad", "zeta_rad", "theta_rad", "d1_m", "d2_m", "d3_m")
ORDERS = (2, 3, 4)
#: folds of the cross-validation
CV_FOLDS = 5
#: minimum points per polynomial term in every training fold
POINTS_PER_TERM = 3
#: the held-out ring of the extrapolation test, and so the extrapolation margin beyond the
#: hangar grid, as a fraction of each angle's hangar span at each end (cal. 2)
EXTRAPOLATION_RING = 0.10


class CalibrationWarning(RascalWarning):
    """Numerical trouble in a calibration fit, or flight data outside its envelope."""


def exponents(order: int) -> NDArray[np.int64]:
    """Monomial exponents of total degree ≤ ``order`` in 3 variables, shape (n_terms, 3).

    Ordered by degree, then lexicographically (``1, z1, z2, z3, z1², z1 z2, …``).
    """
    rows = []
    for deg in range(order + 1):
        for combo in combinations_with_replacement(range(3), deg):
            e = [0, 0, 0]
            for j in combo:
                e[j] += 1
            rows.append(e)
    return np.array(rows, dtype=np.int64)


def monomials(zT: Array, exps: NDArray[np.int64]) -> Array:
    """Monomials of standardised distances ``zT`` (3, n) for ``exps`` (m, 3): shape (m, n).

    Each monomial of degree d ≥ 1 is one of degree d − 1 (earlier in ``exps``) times one
    variable, so the m rows cost one product each, written contiguously.
    """
    out = np.empty((exps.shape[0], zT.shape[1]))
    row = {}
    for m, e in enumerate(map(tuple, exps.tolist())):
        row[e] = m
        nz = [j for j in range(3) if e[j]]
        if not nz:
            out[m] = 1.0
            continue
        j = nz[-1]
        parent = tuple(v - (i == j) for i, v in enumerate(e))
        if parent in row:
            np.multiply(out[row[parent]], zT[j], out=out[m])
        else:  # exponents not closed under lowering (not from exponents()): directly
            out[m] = np.prod([zT[i] ** e[i] for i in range(3)], axis=0)
    return out


def design_matrix(z: Array, exps: NDArray[np.int64]) -> Array:
    """Monomials of standardised distances ``z`` (n, 3) for ``exps`` (m, 3): shape (n, m)."""
    return monomials(np.ascontiguousarray(np.asarray(z, float).T), exps).T


@dataclass(frozen=True)
class AngleFit:
    """One calibration equation (cal. 1) and its fit statistics.

    Attributes
    ----------
    order : int
    exponents : ndarray, shape (n_terms, 3)
    coefficients : ndarray, shape (n_terms,)
        rad.
    fit_rms_rad, max_residual_rad, cv_rms_rad : float
        RMS and largest residual on the fitting points, and k-fold cross-validated RMS.
    condition_number : float
        Of the standardised design matrix.
    angle_min_rad, angle_max_rad : float
        The angle range of the hangar points.
    margin_rad : float
        The extrapolation margin beyond that range (cal. 2): ``EXTRAPOLATION_RING`` of the
        span.
    n_points : int
    cv_by_order : dict of int to float
        Cross-validated RMS of every order considered (for the record).
    extrapolation_rms_rad : float
        RMS error of this angle on the held-out ring of the extrapolation test (cal. 2):
        the error of a sample extrapolated up to ``margin`` beyond the hangar grid. NaN
        when not measured (a calibration of format 1): then nothing is extrapolated.
    """

    order: int
    exponents: NDArray[np.int64]
    coefficients: Array
    fit_rms_rad: float
    max_residual_rad: float
    cv_rms_rad: float
    condition_number: float
    angle_min_rad: float
    angle_max_rad: float
    margin_rad: float
    n_points: int
    cv_by_order: Mapping[int, float] = field(default_factory=dict)
    extrapolation_rms_rad: float = math.nan


@dataclass(frozen=True)
class BladeCalibration:
    """A blade's standardisation, distance envelope and three angle equations."""

    blade: int
    mean_m: Array  # (3,)
    scale_m: Array  # (3,)
    d_min_m: Array  # (3,)
    d_max_m: Array  # (3,)
    d_margin_m: Array  # (3,)
    angles: Mapping[str, AngleFit]

    def standardise(self, d_m: Array) -> Array:
        """``z = (d − mean) / scale``, shape (n, 3)."""
        return (d_m - self.mean_m) / self.scale_m

    def sigma_rad(self, name: str, excess: Array) -> Array:
        """1-σ calibration error of ``name`` at an :attr:`LaserAngles.excess` (cal. 2):
        the cross-validated RMS inside the grid; the extrapolation test's RMS within the
        margin; beyond it, that RMS growing as ``excess^(order + 1)``, as a polynomial's
        extrapolation error does (inf beyond the distance envelope, NaN where invalid)."""
        f = self.angles[name]
        x = np.asarray(excess, float)
        with np.errstate(invalid="ignore", over="ignore"):
            return np.where(x <= 0, f.cv_rms_rad,
                            f.extrapolation_rms_rad * np.maximum(x, 1.0) ** (f.order + 1))


@dataclass(frozen=True)
class Calibration:
    """A whole laser calibration (``CAL.toml``)."""

    blades: Mapping[int, BladeCalibration]
    provenance: Mapping[str, str]
    source: str = "<memory>"
    sha256: str = ""


@dataclass(frozen=True)
class HangarData:
    """Hangar calibration points (ICD section 4), arrays of shape (n,)."""

    blade: NDArray[np.int64]
    angles_rad: Array  # (n, 3): beta, zeta, theta
    d_m: Array  # (n, 3)
    source: str = "<memory>"
    sha256: str = ""

    def select(self, blade: int) -> tuple[Array, Array]:
        """``(angles_rad, d_m)`` of one blade."""
        m = self.blade == blade
        return self.angles_rad[m], self.d_m[m]

    @property
    def blades(self) -> list[int]:
        return sorted(int(b) for b in np.unique(self.blade))


# --------------------------------------------------------------------------- hangar CSV


def read_hangar_csv(path: str | Path) -> HangarData:
    """Read hangar points (ICD section 4).

    Raises
    ------
    CalibrationError
        Missing file or column (named), or a non-numeric value (row and column given; rows
        are counted as lines of the file, the header being line 1).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except IsADirectoryError:
        raise CalibrationError(f"{p}: is a directory, expected a hangar CSV file") from None
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read hangar data ({exc.strerror})") from None
    import io

    import pandas as pd  # only here: the reduction itself never needs pandas

    try:
        df = pd.read_csv(io.BytesIO(raw), dtype=str, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: not a readable CSV file ({' '.join(str(exc).split())})"
                               ) from None
    df.columns = [c.strip() for c in df.columns]
    for col in HANGAR_COLUMNS:
        if col not in df.columns:
            raise CalibrationError(f"{p}: missing column '{col}' (expected "
                                   f"{','.join(HANGAR_COLUMNS)})")
    if len(df) == 0:
        raise CalibrationError(f"{p}: no calibration points")
    values = {}
    for col in HANGAR_COLUMNS:
        num = pd.to_numeric(df[col].str.strip(), errors="coerce")
        bad = num.isna() | ~np.isfinite(num.to_numpy(dtype=float, na_value=np.nan))
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise CalibrationError(f"{p}: line {i + 2}, column '{col}': non-numeric value "
                                   f"{df[col].iloc[i]!r}")
        values[col] = num.to_numpy(dtype=float)
    blade = values["blade"]
    if np.any(blade != np.round(blade)) or np.any(blade < 1):
        i = int(np.flatnonzero((blade != np.round(blade)) | (blade < 1))[0])
        raise CalibrationError(f"{p}: line {i + 2}, column 'blade': expected a blade number "
                               f">= 1, got {df['blade'].iloc[i]!r}")
    return HangarData(
        blade=blade.astype(np.int64),
        angles_rad=np.column_stack([values["beta_rad"], values["zeta_rad"],
                                    values["theta_rad"]]),
        d_m=np.column_stack([values["d1_m"], values["d2_m"], values["d3_m"]]),
        source=str(p), sha256=hashlib.sha256(raw).hexdigest())


# --------------------------------------------------------------------------- fitting


def _lstsq(A: Array, y: Array) -> Array:
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return coef


def _folds(n: int, k: int, seed: int) -> list[NDArray[np.int64]]:
    idx = np.random.default_rng(seed).permutation(n)
    return [idx[i::k] for i in range(k)]


def cross_validated_rms(z: Array, y: Array, exps: NDArray[np.int64], folds: Sequence[Array]
                        ) -> tuple[float, float]:
    """k-fold cross-validated RMS of a polynomial fit, and its standard error.

    Returns
    -------
    rms, se : float
        RMS over all held-out residuals; standard error from the spread of the folds'
        mean squared errors.
    """
    A = design_matrix(z, exps)
    sq = np.empty(y.size)
    fold_mse = []
    for test in folds:
        train = np.setdiff1d(np.arange(y.size), test, assume_unique=True)
        coef = _lstsq(A[train], y[train])
        r = A[test] @ coef - y[test]
        sq[test] = r * r
        fold_mse.append(float(np.mean(r * r)))
    mse = float(np.mean(sq))
    se_mse = float(np.std(fold_mse, ddof=1) / math.sqrt(len(folds)))
    rms = math.sqrt(mse)
    return rms, se_mse / (2.0 * rms) if rms > 0 else 0.0


def _fit_angle(z: Array, y: Array, order: int | str, folds: Sequence[Array], blade: int,
               name: str) -> AngleFit:
    n = y.size
    n_train = n - max(len(f) for f in folds)
    supported = [o for o in ORDERS if n_train >= POINTS_PER_TERM * len(exponents(o))]
    if order == "auto":
        if not supported:
            need = POINTS_PER_TERM * len(exponents(2)) * CV_FOLDS // (CV_FOLDS - 1) + 1
            raise CalibrationError(f"blade {blade}: {n} hangar points are too few for a "
                                   f"quadratic calibration (need at least {need})")
        candidates = supported
    else:
        o = int(order)
        if o not in ORDERS:
            raise CalibrationError(f"order must be 2, 3, 4 or 'auto', got {order!r}")
        if len(exponents(o)) >= n:
            raise CalibrationError(f"blade {blade}: {n} hangar points are too few for order "
                                   f"{o} ({len(exponents(o))} terms)")
        candidates = [o]
    cv: dict[int, tuple[float, float]] = {}
    for o in candidates:
        exps = exponents(o)
        if n_train > len(exps):
            cv[o] = cross_validated_rms(z, y, exps, folds)
        else:
            cv[o] = (math.nan, math.nan)
    if order == "auto":
        best = min(cv, key=lambda o: cv[o][0])
        limit = cv[best][0] + cv[best][1]
        chosen = min(o for o in cv if cv[o][0] <= limit)
    else:
        chosen = candidates[0]
    exps = exponents(chosen)
    A = design_matrix(z, exps)
    rank = np.linalg.matrix_rank(A)
    if rank < A.shape[1]:
        raise CalibrationError(f"blade {blade}, {name}: the hangar points are degenerate "
                               f"(duplicate or collinear points; design rank {rank} of "
                               f"{A.shape[1]} for order {chosen})")
    coef = _lstsq(A, y)
    resid = A @ coef - y
    cond = float(np.linalg.cond(A))
    if cond > 1e8:
        import warnings

        warnings.warn(f"blade {blade}, {name}: ill-conditioned calibration fit "
                      f"(condition number {cond:.3g})", CalibrationWarning, stacklevel=3)
    span = float(y.max() - y.min())
    return AngleFit(
        order=chosen, exponents=exps, coefficients=coef,
        fit_rms_rad=float(np.sqrt(np.mean(resid**2))),
        max_residual_rad=float(np.max(np.abs(resid))),
        cv_rms_rad=float(cv[chosen][0]), condition_number=cond,
        angle_min_rad=float(y.min()), angle_max_rad=float(y.max()),
        margin_rad=EXTRAPOLATION_RING * span, n_points=int(n),
        cv_by_order={o: float(v[0]) for o, v in cv.items()})


def fit_blade(blade: int, angles_rad: Array, d_m: Array, order: int | str = "auto",
              seed: int = 0) -> BladeCalibration:
    """Fit the three calibration equations of one blade (cal. 1).

    Parameters
    ----------
    angles_rad : ndarray, shape (n, 3)
        β, ζ, θ set in the fixture.
    d_m : ndarray, shape (n, 3)
        d1, d2, d3.
    order : 2, 3, 4 or "auto"
    seed : int
        Seed of the cross-validation folds.
    """
    n = d_m.shape[0]
    if n < 2:
        raise CalibrationError(f"blade {blade}: {n} hangar point(s) is too few")
    mean = d_m.mean(axis=0)
    scale = d_m.std(axis=0)
    if np.any(scale <= 1e-9):
        j = int(np.argmin(scale))
        raise CalibrationError(f"blade {blade}: distance d{j + 1} does not vary across the "
                               f"hangar points, so the fit is singular")
    z = (d_m - mean) / scale
    folds = _folds(n, CV_FOLDS, seed)
    fits = {name: _fit_angle(z, angles_rad[:, i], order, folds, blade, name)
            for i, name in enumerate(ANGLES)}
    rms = extrapolation_test(z, angles_rad, {name: f.order for name, f in fits.items()}, blade)
    fits = {name: replace(f, extrapolation_rms_rad=rms[name]) for name, f in fits.items()}
    d_min, d_max = d_m.min(axis=0), d_m.max(axis=0)
    return BladeCalibration(blade, mean, scale, d_min, d_max,
                            EXTRAPOLATION_RING * (d_max - d_min), fits)


def extrapolation_test(z: Array, angles_rad: Array, orders: Mapping[str, int], blade: int,
                       ring: float = EXTRAPOLATION_RING) -> dict[str, float]:
    """The calibration's extrapolation error, measured (cal. 2).

    For each angle in turn, the hangar points in the outer ``ring`` of its span at either
    end are held out; every equation is fitted, at its own order, to the inner points and
    evaluated on the held-out ring, which lies up to ``ring`` of the span beyond the
    inner points' range. The RMS error of each equation over the three rings is the
    error of a flight sample extrapolated up to that far beyond the whole grid. It holds
    the hangar points' own noise, so it is conservative. NaN (and a warning) when the
    inner points are too few for an order.
    """
    sq: dict[str, list[Array]] = {name: [] for name in ANGLES}
    lo, hi = angles_rad.min(axis=0), angles_rad.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    for a in range(3):
        u = (angles_rad[:, a] - lo[a]) / span[a]
        out = (u < ring) | (u > 1.0 - ring)
        if not out.any():
            continue
        for i, name in enumerate(ANGLES):
            exps = exponents(orders[name])
            if (~out).sum() < POINTS_PER_TERM * len(exps):
                import warnings

                warnings.warn(f"blade {blade}: too few hangar points inside the outer ring "
                              f"to measure the {name} equation's extrapolation error; "
                              "nothing will be extrapolated", CalibrationWarning, stacklevel=3)
                return dict.fromkeys(ANGLES, math.nan)
            coef = _lstsq(design_matrix(z[~out], exps), angles_rad[~out, i])
            sq[name].append((design_matrix(z[out], exps) @ coef - angles_rad[out, i]) ** 2)
    return {name: float(np.sqrt(np.mean(np.concatenate(v)))) if v else math.nan
            for name, v in sq.items()}


def fit_calibration(hangar: HangarData, order: int | str = "auto",
                    blades: Iterable[int] | None = None) -> Calibration:
    """Fit every (or the selected) blade of a hangar run.

    Raises
    ------
    CalibrationError
        A selected blade missing from the data, too few points, or degenerate points.
    """
    chosen = hangar.blades if blades is None else sorted(set(blades))
    for b in chosen:
        if b not in hangar.blades:
            raise CalibrationError(f"{hangar.source}: no hangar points for blade {b} "
                                   f"(the file has blades {hangar.blades})")
    fitted = {b: fit_blade(b, *hangar.select(b), order=order) for b in chosen}
    prov = {
        "hangar_file": Path(hangar.source).name,
        "hangar_sha256": hangar.sha256,
        "created_utc": _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat(),
        "software_version": __version__,
        "order_requested": str(order),
    }
    return Calibration(fitted, prov)


# --------------------------------------------------------------------------- applying


@dataclass(frozen=True)
class LaserAngles:
    """Laser-derived angles of one blade, shape (n,) each (cal. 1–2).

    Attributes
    ----------
    beta, zeta, theta : ndarray
        rad, inside the hangar grid only; NaN elsewhere.
    invalid : ndarray of bool
        A distance was NaN or outside ``[laser_min_m, laser_max_m]`` (lost reflection).
    outside_envelope : ndarray of bool
        A valid sample beyond the extrapolation margin (cal. 2).
    excess : ndarray
        How far a valid sample lies beyond the hangar grid, in margins: the largest over
        the three angles of its distance beyond the grid's range divided by that angle's
        ``margin_rad`` (0 inside, up to 1 within the margin); inf beyond the distance
        envelope, NaN where invalid.
    extrapolated : ndarray, shape (n, 3)
        β, ζ, θ of every valid sample, the grid's or not (NaN where invalid): beyond the
        grid, the equations extrapolated, with the error :meth:`BladeCalibration.sigma_rad`
        gives.
    """

    beta: Array
    zeta: Array
    theta: Array
    invalid: NDArray[np.bool_]
    outside_envelope: NDArray[np.bool_]
    excess: Array
    extrapolated: Array

    @property
    def in_margin(self) -> NDArray[np.bool_]:
        """Beyond the grid, within the extrapolation margin."""
        with np.errstate(invalid="ignore"):
            return (self.excess > 0) & (self.excess <= 1)


def evaluate(bc: BladeCalibration, d_m: Array, chunk: int = 1 << 16) -> Array:
    """Raw polynomial evaluation (cal. 1), no validity checks: angles shape (n, 3)."""
    out = np.empty((d_m.shape[0], 3))
    top = max(f.order for f in bc.angles.values())
    exps = exponents(top)
    C = np.zeros((exps.shape[0], 3))
    for i, name in enumerate(ANGLES):
        f = bc.angles[name]
        C[: f.exponents.shape[0], i] = f.coefficients
    for a in range(0, d_m.shape[0], chunk):
        zT = np.ascontiguousarray(bc.standardise(d_m[a:a + chunk]).T)
        out[a:a + chunk] = (C.T @ monomials(zT, exps)).T
    return out


def apply_calibration(bc: BladeCalibration, d_m: Array, laser_min_m: float,
                      laser_max_m: float) -> LaserAngles:
    """Turn flight distances into angles, vectorised (cal. 1), flagging what is not valid
    and how far beyond the hangar grid a sample lies (cal. 2).

    Parameters
    ----------
    d_m : ndarray, shape (n, 3)
    laser_min_m, laser_max_m : float
        The ICD's valid window; outside it a reading is a lost reflection.
    """
    d = np.asarray(d_m, float)
    invalid = ~rows_all(np.isfinite(d) & (d >= laser_min_m) & (d <= laser_max_m))
    ang = evaluate(bc, np.where(invalid[:, None], bc.mean_m, d))
    excess = np.zeros(d.shape[0])
    for i, name in enumerate(ANGLES):
        f = bc.angles[name]
        beyond = np.maximum(f.angle_min_rad - ang[:, i], ang[:, i] - f.angle_max_rad)
        excess = np.maximum(excess, np.where(beyond > 0, beyond / max(f.margin_rad, 1e-12),
                                             0.0))
    lo, hi = bc.d_min_m - bc.d_margin_m, bc.d_max_m + bc.d_margin_m
    excess[~rows_all((d >= lo) & (d <= hi))] = np.inf
    if not all(np.isfinite(f.extrapolation_rms_rad) for f in bc.angles.values()):
        excess[excess > 0] = np.inf  # the extrapolation error is not known: none is made
    excess[invalid] = np.nan
    ang[invalid] = np.nan
    with np.errstate(invalid="ignore"):
        outside = excess > 1
        grid = np.where((excess == 0)[:, None], ang, np.nan)
    return LaserAngles(grid[:, 0], grid[:, 1], grid[:, 2], invalid, outside, excess, ang)


# --------------------------------------------------------------------------- checking


@dataclass(frozen=True)
class AngleCheck:
    """Residuals of one calibration equation on a set of points."""

    rms_rad: float
    max_rad: float
    n: int
    cv_rms_rad: float
    drifted: bool


def check_calibration(cal: Calibration, hangar: HangarData) -> dict[int, dict[str, AngleCheck]]:
    """Residuals of ``cal`` on other hangar points (a pre- or post-flight cal check).

    An angle is flagged ``drifted`` when its RMS residual exceeds the fit's own
    cross-validated RMS by more than three standard errors of an RMS of ``n`` points,
    ``cv · (1 + 3/√(2n))``: more than the calibration's own error can explain.
    """
    out: dict[int, dict[str, AngleCheck]] = {}
    for b in hangar.blades:
        bc = cal.blades.get(b)
        if bc is None:
            raise CalibrationError(f"{cal.source}: calibration has no blade {b}, which "
                                   f"{hangar.source} has")
        ang, d = hangar.select(b)
        pred = evaluate(bc, d)
        out[b] = {}
        for i, name in enumerate(ANGLES):
            r = pred[:, i] - ang[:, i]
            n = r.size
            rms = float(np.sqrt(np.mean(r * r)))
            cv = bc.angles[name].cv_rms_rad
            out[b][name] = AngleCheck(rms, float(np.max(np.abs(r))), n, cv,
                                      bool(rms > cv * (1 + 3 / math.sqrt(2 * n))))
    return out


def require_blades(cal: Calibration, n_blades: int) -> None:
    """Raise if the calibration lacks a blade 1..``n_blades``, naming it."""
    for b in range(1, n_blades + 1):
        if b not in cal.blades:
            raise CalibrationError(f"{cal.source}: calibration has no blade {b}, but the "
                                   f"aircraft configuration has {n_blades} blades")


# --------------------------------------------------------------------------- TOML


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(_fmt(x) for x in (v.tolist() if isinstance(v, np.ndarray)
                                                 else v)) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(cal: Calibration) -> str:
    """Serialise a calibration (``docs/calibration.md`` gives the format)."""
    lines = [f"format = {FORMAT_VERSION}", "", "[provenance]"]
    lines += [f"{k} = {_fmt(v)}" for k, v in cal.provenance.items()]
    for b, bc in sorted(cal.blades.items()):
        lines += ["", f"[blade.{b}]", f"mean_m = {_fmt(bc.mean_m)}",
                  f"scale_m = {_fmt(bc.scale_m)}",
                  f"d_min_m = {_fmt(bc.d_min_m)}", f"d_max_m = {_fmt(bc.d_max_m)}",
                  f"d_margin_m = {_fmt(bc.d_margin_m)}"]
        for name in ANGLES:
            f = bc.angles[name]
            lines += ["", f"[blade.{b}.{name}]", f"order = {f.order}",
                      f"exponents = {_fmt(f.exponents)}",
                      f"coefficients = {_fmt(f.coefficients)}",
                      f"fit_rms_rad = {_fmt(f.fit_rms_rad)}",
                      f"max_residual_rad = {_fmt(f.max_residual_rad)}",
                      f"cv_rms_rad = {_fmt(f.cv_rms_rad)}",
                      f"condition_number = {_fmt(f.condition_number)}",
                      f"angle_min_rad = {_fmt(f.angle_min_rad)}",
                      f"angle_max_rad = {_fmt(f.angle_max_rad)}",
                      f"margin_rad = {_fmt(f.margin_rad)}",
                      f"extrapolation_rms_rad = {_fmt(f.extrapolation_rms_rad)}",
                      f"n_points = {f.n_points}"]
            if f.cv_by_order:
                lines.append("cv_rms_by_order_rad = { " + ", ".join(
                    f'"{o}" = {_fmt(v)}' for o, v in sorted(f.cv_by_order.items())) + " }")
    return "\n".join(lines) + "\n"


def _vec(tab: Mapping[str, Any], key: str, n: int | None, where: str, src: str) -> Array:
    if key not in tab:
        raise CalibrationError(f"{src}: missing key '{where}.{key}'")
    v = tab[key]
    if not isinstance(v, list | tuple | np.ndarray) or not all(
            isinstance(x, int | float | np.number) and not isinstance(x, bool) for x in v):
        raise CalibrationError(f"{src}: '{where}.{key}' must be an array of numbers")
    a = np.asarray(v, dtype=float)
    if a.ndim != 1 or (n is not None and a.size != n):
        raise CalibrationError(f"{src}: '{where}.{key}' has the wrong shape "
                               f"{a.shape}; expected ({n if n is not None else 'n'},)")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{src}: '{where}.{key}' holds NaN or infinite values")
    return a


def _num(tab: Mapping[str, Any], key: str, where: str, src: str, *,
         finite: bool = False) -> float:
    if key not in tab:
        raise CalibrationError(f"{src}: missing key '{where}.{key}'")
    v = tab[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise CalibrationError(f"{src}: '{where}.{key}' must be a number, got {v!r}")
    if finite and not math.isfinite(v):
        raise CalibrationError(f"{src}: '{where}.{key}' must be finite, got {v!r}")
    return float(v)


def _int(tab: Mapping[str, Any], key: str, where: str, src: str, lo: int = 0) -> int:
    if key not in tab:
        raise CalibrationError(f"{src}: missing key '{where}.{key}'")
    v = tab[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise CalibrationError(f"{src}: '{where}.{key}' must be an integer, got {v!r}")
    if v < lo:
        raise CalibrationError(f"{src}: '{where}.{key}' = {v} must be >= {lo}")
    return v


def _show(key: object) -> str:
    """A key as it goes into a one-line message (control characters escaped)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(key))


def _is_number(name: object) -> bool:
    return isinstance(name, str) and name.isascii() and name.isdigit()


def _table(doc: Any, where: str, src: str) -> Mapping[str, Any]:
    if not isinstance(doc, Mapping):
        raise CalibrationError(f"{src}: [{where}] must be a table, got {type(doc).__name__}")
    return doc


def _cv_by_order(at: Mapping[str, Any], where: str, src: str) -> dict[int, float]:
    tab = _table(at.get("cv_rms_by_order_rad", {}), f"{where}.cv_rms_by_order_rad", src)
    out: dict[int, float] = {}
    for o in tab:
        if not _is_number(o):
            raise CalibrationError(f"{src}: unknown key '{where}.cv_rms_by_order_rad.{_show(o)}' "
                                   "(expected a polynomial order)")
        out[int(o)] = _num(tab, o, f"{where}.cv_rms_by_order_rad", src)
    return out


def parse_calibration(doc: Mapping[str, Any], *, source: str = "<memory>", sha256: str = ""
                      ) -> Calibration:
    """Validate a parsed ``CAL.toml`` document.

    Raises
    ------
    CalibrationError
        Naming the key: unknown format, a missing blade or key, a wrong type or shape,
        NaN or infinite values where the calibration equations need numbers.
    """
    src = source
    fmt = doc.get("format")
    if isinstance(fmt, bool) or fmt != FORMAT_VERSION:
        raise CalibrationError(f"{src}: unknown calibration format {fmt!r} "
                               f"(this version reads format = {FORMAT_VERSION})")
    blades_tab = doc.get("blade")
    if not isinstance(blades_tab, Mapping) or not blades_tab:
        raise CalibrationError(f"{src}: no [blade.N] tables")
    blades: dict[int, BladeCalibration] = {}
    for key, tab in blades_tab.items():
        if not (_is_number(key) and int(key) >= 1):
            raise CalibrationError(f"{src}: unknown key 'blade.{_show(key)}' (expected a blade "
                                   "number)")
        w = f"blade.{key}"
        tab = _table(tab, w, src)
        angles = {}
        for name in ANGLES:
            if name not in tab:
                raise CalibrationError(f"{src}: missing table [{w}.{name}]")
            aw = f"{w}.{name}"
            at = _table(tab[name], aw, src)
            order = _int(at, "order", aw, src)
            if order not in ORDERS:
                raise CalibrationError(f"{src}: '{aw}.order' = {order}, expected 2, 3 or 4")
            exps = exponents(order)
            if "exponents" in at:
                try:
                    same = np.array_equal(np.asarray(at["exponents"], dtype=float), exps)
                except (TypeError, ValueError):
                    same = False
                if not same:
                    raise CalibrationError(f"{src}: '{aw}.exponents' do not match order {order}")
            coef = _vec(at, "coefficients", exps.shape[0], aw, src)
            lo = _num(at, "angle_min_rad", aw, src, finite=True)
            hi = _num(at, "angle_max_rad", aw, src, finite=True)
            if not lo <= hi:
                raise CalibrationError(f"{src}: '{aw}.angle_min_rad' = {lo} must not exceed "
                                       f"'{aw}.angle_max_rad' = {hi}")
            margin = _num(at, "margin_rad", aw, src, finite=True)
            if margin < 0:
                raise CalibrationError(f"{src}: '{aw}.margin_rad' = {margin} must be >= 0")
            # absent in format-1 files: unknown, so nothing is extrapolated (cal. 2)
            extrap = (_num(at, "extrapolation_rms_rad", aw, src)
                      if "extrapolation_rms_rad" in at else math.nan)
            if extrap < 0:
                raise CalibrationError(f"{src}: '{aw}.extrapolation_rms_rad' = {extrap} must "
                                       "be >= 0")
            angles[name] = AngleFit(
                order=order, exponents=exps, coefficients=coef,
                fit_rms_rad=_num(at, "fit_rms_rad", aw, src),
                max_residual_rad=_num(at, "max_residual_rad", aw, src),
                cv_rms_rad=_num(at, "cv_rms_rad", aw, src),
                condition_number=_num(at, "condition_number", aw, src),
                angle_min_rad=lo, angle_max_rad=hi, margin_rad=margin,
                n_points=_int(at, "n_points", aw, src),
                cv_by_order=_cv_by_order(at, aw, src),
                extrapolation_rms_rad=extrap,
            )
        scale = _vec(tab, "scale_m", 3, w, src)
        if np.any(scale <= 0):
            raise CalibrationError(f"{src}: '{w}.scale_m' must be positive")
        d_min, d_max = _vec(tab, "d_min_m", 3, w, src), _vec(tab, "d_max_m", 3, w, src)
        if np.any(d_min > d_max):
            raise CalibrationError(f"{src}: '{w}.d_min_m' must not exceed '{w}.d_max_m'")
        d_margin = _vec(tab, "d_margin_m", 3, w, src)
        if np.any(d_margin < 0):
            raise CalibrationError(f"{src}: '{w}.d_margin_m' must be >= 0")
        blades[int(key)] = BladeCalibration(
            int(key), _vec(tab, "mean_m", 3, w, src), scale, d_min, d_max, d_margin, angles)
    prov_tab = _table(doc.get("provenance", {}), "provenance", src)
    prov = {str(k): str(v) for k, v in prov_tab.items()}
    return Calibration(blades, prov, source=source, sha256=sha256)


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate ``CAL.toml``.

    Raises
    ------
    CalibrationError
        Missing or unreadable file, not TOML, unknown format, wrong shapes, NaN values.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except IsADirectoryError:
        raise CalibrationError(f"{p}: is a directory, expected a calibration TOML file") from None
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read calibration ({exc.strerror})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError(f"{p}: not valid TOML ({exc})") from None
    return parse_calibration(doc, source=str(p), sha256=hashlib.sha256(raw).hexdigest())


def shipped_calibration_path() -> Path:
    """``calibrations/rascal-uh60-lasers.toml``, the default calibration of ``run``."""
    from .resources import calibrations_dir

    return calibrations_dir() / "rascal-uh60-lasers.toml"
