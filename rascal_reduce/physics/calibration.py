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
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from itertools import combinations_with_replacement
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    ValidationInfo,
    field_validator,
    model_validator,
)

from rascal_reduce import __version__
from rascal_reduce.core.arrays import rows_all
from rascal_reduce.core.errors import CalibrationError, RascalWarning
from rascal_reduce.core.validation import number_key, read_input, read_toml, validate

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


@lru_cache(maxsize=32)
def exponents(order: int) -> NDArray[np.int64]:
    """Monomial exponents of total degree ≤ ``order`` in 3 variables, shape (n_terms, 3),
    read-only (cached: the stream evaluates a few samples at a time).

    Ordered by degree, then lexicographically (``1, z1, z2, z3, z1², z1 z2, …``).
    """
    rows = []
    for deg in range(order + 1):
        for combo in combinations_with_replacement(range(3), deg):
            e = [0, 0, 0]
            for j in combo:
                e[j] += 1
            rows.append(e)
    out = np.array(rows, dtype=np.int64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _monomial_plan(exps_bytes: bytes) -> tuple[tuple[int, int, int], ...]:
    """Per monomial its earlier parent row and the variable it is multiplied by: (m, −1,
    −1) for the constant, (m, −2, −2) for one not closed under lowering."""
    exps = np.frombuffer(exps_bytes, np.int64).reshape(-1, 3)
    row: dict[tuple[int, ...], int] = {}
    plan = []
    for m, e in enumerate(map(tuple, exps.tolist())):
        row[e] = m
        nz = [j for j in range(3) if e[j]]
        if not nz:
            plan.append((m, -1, -1))
            continue
        j = nz[-1]
        parent = tuple(v - (i == j) for i, v in enumerate(e))
        plan.append((m, row[parent], j) if parent in row else (m, -2, -2))
    return tuple(plan)


def monomials(zT: Array, exps: NDArray[np.int64]) -> Array:
    """Monomials of standardised distances ``zT`` (3, n) for ``exps`` (m, 3): shape (m, n).

    Each monomial of degree d ≥ 1 is one of degree d − 1 (earlier in ``exps``) times one
    variable, so the m rows cost one product each, written contiguously.
    """
    out = np.empty((exps.shape[0], zT.shape[1]))
    for m, parent, j in _monomial_plan(np.ascontiguousarray(exps, np.int64).tobytes()):
        if parent == -1:
            out[m] = 1.0
        elif parent >= 0:
            np.multiply(out[parent], zT[j], out=out[m])
        else:  # exponents not closed under lowering (not from exponents()): directly
            e = exps[m]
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
    raw = read_input(p, CalibrationError, "a hangar CSV file", "hangar data")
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

    def in_margin(self, rows: slice = slice(None)) -> NDArray[np.bool_]:
        """Which of the samples ``rows`` lie beyond the grid, within the extrapolation
        margin (only those rows are read: the record may be hours, spilled)."""
        excess = self.excess[rows]
        with np.errstate(invalid="ignore"):
            return (excess > 0) & (excess <= 1)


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


def _vector(n: int | None) -> Callable[[list[float], ValidationInfo], list[float]]:
    """A check of an array of ``n`` finite numbers (``None``: one per term of ``order``)."""

    def check(v: list[float], info: ValidationInfo) -> list[float]:
        order = info.data.get("order")
        want = n if n is not None else len(exponents(order)) if order is not None else len(v)
        if len(v) != want:
            raise ValueError(f"has the wrong shape ({len(v)},); expected ({want},)")
        if not all(map(math.isfinite, v)):
            raise ValueError("holds NaN or infinite values")
        return v

    return check


#: strict, and a key this version does not know is an error naming it (a misspelt key
#: would otherwise be silently ignored: "no silent fallbacks"); NaN only where a field
#: allows it (the fit statistics)
_CAL = ConfigDict(strict=True, extra="forbid", frozen=True)
_Vec3 = Annotated[list[float], AfterValidator(_vector(3))]
_BladeKey = Annotated[str, AfterValidator(number_key("a blade number"))]
_OrderKey = Annotated[str, AfterValidator(number_key("a polynomial order", 0))]


class _Angle(BaseModel):
    model_config = _CAL
    order: Annotated[int, Field(ge=ORDERS[0], le=ORDERS[-1])]
    exponents: Any = None  # optional; whatever array it is must equal exponents(order)
    coefficients: Annotated[list[float], AfterValidator(_vector(None))]
    angle_min_rad: FiniteFloat
    angle_max_rad: FiniteFloat
    margin_rad: Annotated[FiniteFloat, Field(ge=0)]
    # absent in format-1 files: unknown (NaN), so nothing is extrapolated (cal. 2)
    extrapolation_rms_rad: float = math.nan
    fit_rms_rad: float
    max_residual_rad: float
    cv_rms_rad: float
    condition_number: float
    n_points: Annotated[int, Field(ge=0)]
    cv_rms_by_order_rad: dict[_OrderKey, float] = Field(default_factory=dict)

    @field_validator("exponents")
    @classmethod
    def _match(cls, exps: Any, info: ValidationInfo) -> Any:
        if exps is not None and "order" in info.data:
            try:
                same = np.array_equal(np.asarray(exps, dtype=float),
                                      exponents(info.data["order"]))
            except (TypeError, ValueError, OverflowError):
                same = False
            if not same:
                raise ValueError(f"do not match order {info.data['order']}")
        return exps

    @field_validator("angle_max_rad")
    @classmethod
    def _ordered(cls, hi: float, info: ValidationInfo) -> float:
        lo = info.data.get("angle_min_rad", hi)
        if hi < lo:
            raise ValueError(f"= {hi} must not be less than angle_min_rad = {lo}")
        return hi

    @field_validator("extrapolation_rms_rad")
    @classmethod
    def _not_negative(cls, v: float) -> float:
        if v < 0:  # NaN is allowed: not measured
            raise ValueError(f"= {v} must be >= 0")
        return v


class _Blade(BaseModel):
    model_config = _CAL
    beta: _Angle
    zeta: _Angle
    theta: _Angle
    mean_m: _Vec3
    scale_m: Annotated[list[Annotated[float, Field(gt=0)]], AfterValidator(_vector(3))]
    d_min_m: _Vec3
    d_max_m: _Vec3
    d_margin_m: Annotated[list[Annotated[float, Field(ge=0)]], AfterValidator(_vector(3))]

    @field_validator("d_max_m")
    @classmethod
    def _ordered(cls, hi: list[float], info: ValidationInfo) -> list[float]:
        if any(a > b for a, b in zip(info.data.get("d_min_m", hi), hi, strict=True)):
            raise ValueError("must not be less than d_min_m")
        return hi


class _CalibrationToml(BaseModel):
    """``CAL.toml`` (``docs/calibration.md``): the format first, then every key."""

    model_config = _CAL
    format: float
    provenance: dict[str, object] = Field(default_factory=dict)
    blade: dict[_BladeKey, _Blade] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _known_format(cls, doc: Any) -> Any:
        fmt = doc.get("format") if isinstance(doc, Mapping) else None
        if isinstance(fmt, bool) or fmt != FORMAT_VERSION:
            raise ValueError(f"unknown calibration format {fmt!r} "
                             f"(this version reads format = {FORMAT_VERSION})")
        return doc

    @model_validator(mode="after")
    def _some_blade(self) -> _CalibrationToml:
        if not self.blade:
            raise ValueError("no [blade.N] tables")
        return self


def parse_calibration(doc: Mapping[str, Any], *, source: str = "<memory>", sha256: str = ""
                      ) -> Calibration:
    """Validate a parsed ``CAL.toml`` document.

    Raises
    ------
    CalibrationError
        Naming the key: unknown format, a missing blade or key, a wrong type or shape,
        NaN or infinite values where the calibration equations need numbers.
    """
    m = validate(_CalibrationToml, doc, source, CalibrationError)

    def fit(a: _Angle) -> AngleFit:
        return AngleFit(
            **a.model_dump(exclude={"exponents", "coefficients", "cv_rms_by_order_rad"}),
            exponents=exponents(a.order), coefficients=np.asarray(a.coefficients),
            cv_by_order={int(o): v for o, v in a.cv_rms_by_order_rad.items()})

    A = np.asarray
    blades = {int(k): BladeCalibration(
        int(k), A(b.mean_m), A(b.scale_m), A(b.d_min_m), A(b.d_max_m), A(b.d_margin_m),
        {name: fit(getattr(b, name)) for name in ANGLES}) for k, b in m.blade.items()}
    return Calibration(blades, {k: str(v) for k, v in m.provenance.items()},
                       source=source, sha256=sha256)


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate ``CAL.toml``.

    Raises
    ------
    CalibrationError
        Missing or unreadable file, not TOML, unknown format, wrong shapes, NaN values.
    """
    doc, sha = read_toml(path, CalibrationError, "a calibration TOML file", "calibration")
    return parse_calibration(doc, source=str(Path(path)), sha256=sha)


def shipped_calibration_path() -> Path:
    """``calibrations/rascal-uh60-lasers.toml``, the default calibration of ``run``."""
    from rascal_reduce.core.resources import calibrations_dir

    return calibrations_dir() / "rascal-uh60-lasers.toml"
