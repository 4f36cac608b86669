"""Multi-blade coordinates: the tip-path plane (ICD section 6; ``docs/estimation.md`` §7).

ICD section 6 defines

    β_k = β_0 + β_1c cos ψ_k + β_1s sin ψ_k + β_d (−1)^(k−1)                    (mbc. 1)

and the same for lag. With N = 4 healthy blades, (mbc. 1) is square and the transform is
exact:

    β_0 = (1/N) Σ β_k,   β_1c = (2/N) Σ β_k cos ψ_k,   β_1s = (2/N) Σ β_k sin ψ_k,
    β_d = (1/N) Σ β_k (−1)^(k−1)                                              (mbc. 2)

With other sets of blades, (mbc. 1) is solved by least squares per sample, over the
blades that are healthy at that instant. Three blades suffice for (β_0, β_1c, β_1s).
Rates are the time derivatives of (mbc. 1), with ψ̇_k = Ω:

    β̇_k = β̇_0 + (β̇_1c + Ω β_1s) cos ψ_k + (β̇_1s − Ω β_1c) sin ψ_k + β̇_d (−1)^(k−1)   (mbc. 3)

Solving (mbc. 1) for the rates gives each coefficient's rate from the blades' rates.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[Any]  # float64 arrays; dtype left to numpy


def basis(psi_k: Array, with_d: bool) -> Array:
    """Rows of (mbc. 1) per sample and blade: shape (n, N, 3 or 4)."""
    N = psi_k.shape[1]
    cols = [np.ones_like(psi_k), np.cos(psi_k), np.sin(psi_k)]
    if with_d:
        sign = (-1.0) ** np.arange(N)
        cols.append(np.broadcast_to(sign, psi_k.shape))
    return np.stack(cols, axis=-1)


#: a partial fit's normal matrix is singular below this determinant, relative to (Σw)³
SINGULAR_DET = 1e-10


def _normal_inverse(w: Array, c: Array, s: Array) -> tuple[Array, ...]:
    """Per row, the inverse of the normal matrix ``Σ_k w_k a_k a_kᵀ`` of (mbc. 1)'s first
    three columns, ``a_k = (1, cos ψ_k, sin ψ_k)``: its six distinct entries
    ``(i00, i01, i02, i11, i12, i22)``, as the adjugate over the determinant; NaN where
    it is singular (``SINGULAR_DET``). ``w``, ``c``, ``s``: shape (m, N), with ``w = 0``
    for a blade left out.

    The per-row 3×3 solves went through ``numpy.linalg.solve`` on stacked matrices and
    ``einsum``; written out, they are a few dozen products per row. With three blades in
    the plane on half its rows (the 30-minute ``[streaming]`` flight), the median 20-s
    chunk went from 0.165 to 0.106 s."""
    N = w.shape[1]
    zero = np.zeros(w.shape[0])
    n00, n01, n02, n11, n12, n22 = (zero,) * 6
    for k in range(N):
        wk, ck, sk = w[:, k], c[:, k], s[:, k]
        wc, ws = wk * ck, wk * sk
        n00, n01, n02 = n00 + wk, n01 + wc, n02 + ws
        n11, n12, n22 = n11 + wc * ck, n12 + wc * sk, n22 + ws * sk
    a00, a01, a02 = n11 * n22 - n12 * n12, n02 * n12 - n01 * n22, n01 * n12 - n02 * n11
    a11, a12, a22 = n00 * n22 - n02 * n02, n01 * n02 - n00 * n12, n00 * n11 - n01 * n01
    det = n00 * a00 + n01 * a01 + n02 * a02
    # singular to rounding: fewer than three blades of weight (three 90° apart give
    # det / (Σw)³ = 4/27)
    singular = ~(np.abs(det) > SINGULAR_DET * n00 ** 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = np.where(singular, np.nan, 1.0 / np.where(singular, 1.0, det))
    return tuple(a * inv_det for a in (a00, a01, a02, a11, a12, a22))


def _trig(psi_k: Array, trig: tuple[Array, Array] | None) -> tuple[Array, Array]:
    """``(cos ψ_k, sin ψ_k)``: ``trig`` if computed already."""
    return trig if trig is not None else (np.cos(psi_k), np.sin(psi_k))


def _part_rows(psi_k: Array, ok: NDArray[np.bool_], idx: NDArray[np.intp],
               trig: tuple[Array, Array] | None) -> tuple[Array, Array]:
    """``cos ψ_k`` and ``sin ψ_k`` of rows ``idx``, 0 where a blade is not ``ok``."""
    cos_k, sin_k = _trig(psi_k[idx], None if trig is None else (trig[0][idx], trig[1][idx]))
    okr = ok[idx]
    return np.where(okr, cos_k, 0.0), np.where(okr, sin_k, 0.0)


def fit_coefficients(values: Array, psi_k: Array, used: NDArray[np.bool_] | None = None,
                     weights: Array | None = None,
                     trig: tuple[Array, Array] | None = None) -> tuple[Array, NDArray[np.int64]]:
    """Per-sample (weighted) least squares for (·_0, ·_1c, ·_1s, ·_d).

    Parameters
    ----------
    values : ndarray, shape (n, N)
        Per-blade angles (or rates); NaN marks a blade that is not usable.
    psi_k : ndarray, shape (n, N)
        Blade azimuths.
    used : ndarray of bool, shape (n, N), optional
        Blades allowed at each sample (default: the finite ones).
    weights : ndarray, shape (n, N), optional
        Inverse variances; default 1.
    trig : (cos ψ_k, sin ψ_k), optional
        Precomputed, to share between calls.

    Returns
    -------
    coef : ndarray, shape (n, 4)
        ``(·_0, ·_1c, ·_1s, ·_d)``. ``·_d`` is NaN unless all N = 4 blades are used. All
        are NaN with fewer than 3 blades.
    blades_used : ndarray of int64, shape (n,)
        Bitmask, bit k−1 set when blade k was used.
    """
    n, N = values.shape
    ok = np.isfinite(values) & np.isfinite(psi_k)
    if used is not None:
        ok &= used
    # small-axis reductions column by column: numpy is slow reducing an axis of length 4
    count = np.zeros(n, dtype=np.int64)
    mask = np.zeros(n, dtype=np.int64)
    for k in range(N):
        count += ok[:, k]
        mask |= ok[:, k].astype(np.int64) << k
    coef = np.full((n, 4), np.nan)
    with_d = N == 4
    if with_d:
        # all four blades: (mbc. 1) is square, and (mbc. 2) is its exact inverse
        full = count == 4
        sel: Any = slice(None) if full.all() else full
        cos_k, sin_k = _trig(psi_k, trig)
        c0 = c1 = c2 = c3 = 0.0
        for k in range(4):
            v = values[sel, k]
            c0 = c0 + v
            c1 = c1 + v * cos_k[sel, k]
            c2 = c2 + v * sin_k[sel, k]
            c3 = c3 + (v if k % 2 == 0 else -v)
        coef[sel, 0] = 0.25 * c0
        coef[sel, 1] = 0.5 * c1
        coef[sel, 2] = 0.5 * c2
        coef[sel, 3] = 0.25 * c3
        part = count == 3
    else:
        part = count >= 3
    if part.any():
        # (weighted) least squares for (·_0, ·_1c, ·_1s) over the healthy blades: the
        # normal equations, solved by their inverse written out (_normal_inverse)
        idx = np.flatnonzero(part)
        w = np.ones((idx.size, N)) if weights is None else np.nan_to_num(weights[idx])
        w = np.where(ok[idx], w, 0.0)
        c, s = _part_rows(psi_k, ok, idx, trig)
        wv = w * np.where(ok[idx], values[idx], 0.0)
        r0, r1, r2 = wv.sum(axis=1), (wv * c).sum(axis=1), (wv * s).sum(axis=1)
        i00, i01, i02, i11, i12, i22 = _normal_inverse(w, c, s)
        coef[idx, 0] = i00 * r0 + i01 * r1 + i02 * r2
        coef[idx, 1] = i01 * r0 + i11 * r1 + i12 * r2
        coef[idx, 2] = i02 * r0 + i12 * r1 + i22 * r2
    return coef, np.where(count >= 3, mask, 0)


def coefficient_sigma(sigma: Array, psi_k: Array, used: NDArray[np.bool_],
                      trig: tuple[Array, Array] | None = None) -> Array:
    """1-σ of the unweighted per-sample fit of :func:`fit_coefficients`, shape (n, 4),
    from the blades' own 1-σ ``sigma`` (n, N), their errors taken as independent (each
    blade has its own calibration and sensors). ``trig``: ``(cos ψ_k, sin ψ_k)``, if
    computed already.

    The coefficients are linear in the blade values, ``c = G v`` with
    ``G = (AᵀA)⁻¹Aᵀ`` over the blades used (mbc. 1, 2), so ``σ²_c,j = Σ_k G²_jk σ²_k``.
    With all four blades, (mbc. 2) gives G directly: ``σ²_0 = σ²_d = Σσ²_k/16``,
    ``σ²_1c = Σ cos²ψ_k σ²_k/4``, ``σ²_1s = Σ sin²ψ_k σ²_k/4``. NaN where the fit is.
    """
    n, N = sigma.shape
    ok = used & np.isfinite(sigma) & np.isfinite(psi_k)
    var = np.where(ok, sigma * sigma, 0.0)
    # small-axis reductions column by column, as in :func:`fit_coefficients`
    count = np.zeros(n, dtype=np.int64)
    for k in range(N):
        count += ok[:, k]
    out = np.full((n, 4), np.nan)
    full = (count == 4) & (N == 4)
    if full.any():
        sel: Any = slice(None) if full.all() else full
        cos_k, sin_k = _trig(psi_k, trig)
        s0 = s1 = s2 = 0.0
        for k in range(4):
            v = var[sel, k]
            c, s = cos_k[sel, k], sin_k[sel, k]
            s0 = s0 + v
            s1 = s1 + c * c * v
            s2 = s2 + s * s * v
        out[sel, 0] = out[sel, 3] = np.sqrt(s0 / 16.0)
        out[sel, 1] = np.sqrt(s1 / 4.0)
        out[sel, 2] = np.sqrt(s2 / 4.0)
    part = (count >= 3) & ~full
    if part.any():
        # G = (AᵀA)⁻¹Aᵀ, column k = (AᵀA)⁻¹ a_k; a left-out blade's a_k and σ² are 0
        idx = np.flatnonzero(part)
        c, s = _part_rows(psi_k, ok, idx, trig)
        okf = ok[idx].astype(float)
        i00, i01, i02, i11, i12, i22 = _normal_inverse(okf, c, s)
        v = var[idx]
        s0 = s1 = s2 = 0.0
        for k in range(N):
            a0, a1, a2 = okf[:, k], c[:, k], s[:, k]
            g0 = i00 * a0 + i01 * a1 + i02 * a2
            g1 = i01 * a0 + i11 * a1 + i12 * a2
            g2 = i02 * a0 + i12 * a1 + i22 * a2
            s0, s1, s2 = s0 + g0 * g0 * v[:, k], s1 + g1 * g1 * v[:, k], s2 + g2 * g2 * v[:, k]
        out[idx, 0], out[idx, 1], out[idx, 2] = np.sqrt(s0), np.sqrt(s1), np.sqrt(s2)
    return out


def tpp_sigma(sigma: dict[str, Array], tpp: dict[str, Array], psi_k: Array, omega: Array,
              used: NDArray[np.bool_], trig: tuple[Array, Array] | None = None
              ) -> dict[str, Array]:
    """The 1-σ of each :func:`tpp_from_blades` coefficient, ``<name>_sigma``, from the
    blades' 1-σ of ``beta``, ``zeta``, ``beta_dot`` and ``zeta_dot`` (n, N each): the
    angles' by :func:`coefficient_sigma`; the rates', by (mbc. 3), ``σ²(ẋ_1c) =
    σ²(fit of the rates)_1c + Ω² σ²(x_1s)`` and likewise for 1s, the two taken as
    independent. ``·_d`` only with every blade of a 4-blade rotor. ``trig``: ``(cos ψ_k,
    sin ψ_k)``, if computed already."""
    out: dict[str, Array] = {}
    trig = _trig(psi_k, trig)
    for name in ("beta", "zeta"):
        sa = coefficient_sigma(sigma[name], psi_k, used, trig)
        sr = coefficient_sigma(sigma[f"{name}_dot"], psi_k, used, trig)
        # (mbc. 3): ẋ_1c = (fit of the rates)_1c − Ω x_1s, ẋ_1s = (…)_1s + Ω x_1c
        rate = np.column_stack([sr[:, 0], np.hypot(sr[:, 1], omega * sa[:, 2]),
                                np.hypot(sr[:, 2], omega * sa[:, 1]), sr[:, 3]])
        for j, suffix in enumerate(("0", "1c", "1s", "d")):
            for col, s in ((f"{name}_{suffix}", sa[:, j]), (f"{name}_{suffix}_dot", rate[:, j])):
                out[f"{col}_sigma"] = np.where(np.isfinite(tpp[col]), s, np.nan)
    return out


def tpp_from_blades(beta: Array, zeta: Array, beta_dot: Array, zeta_dot: Array,
                    psi_k: Array, omega: Array, used: NDArray[np.bool_] | None = None,
                    weights: dict[str, Array] | None = None,
                    trig: tuple[Array, Array] | None = None) -> dict[str, Array]:
    """``tpp.parquet`` columns (ICD section 6) from per-blade estimates, shape (n, N) each
    (``trig``: ``(cos ψ_k, sin ψ_k)``, if computed already).

    Returns
    -------
    dict
        ``beta_0, beta_1c, beta_1s, beta_d, zeta_0, …, zeta_d``, their ``*_dot`` rates, and
        ``blades_used`` (bitmask, int64).
    """
    out: dict[str, Array] = {}
    wts = weights or {}
    mask_all = None
    trig = _trig(psi_k, trig)
    for name, ang, rate in (("beta", beta, beta_dot), ("zeta", zeta, zeta_dot)):
        c, mask = fit_coefficients(ang, psi_k, used, wts.get(name), trig)
        cr, _ = fit_coefficients(rate, psi_k, used, wts.get(name), trig)
        # (mbc. 3): the fit of the rates gives (ẋ_0, ẋ_1c + Ω x_1s, ẋ_1s − Ω x_1c, ẋ_d)
        d0, dd = cr[:, 0], cr[:, 3]
        d1c, d1s = cr[:, 1] - omega * c[:, 2], cr[:, 2] + omega * c[:, 1]
        for j, suffix in enumerate(("0", "1c", "1s", "d")):
            out[f"{name}_{suffix}"] = c[:, j]
        for suffix, v in (("0", d0), ("1c", d1c), ("1s", d1s), ("d", dd)):
            out[f"{name}_{suffix}_dot"] = v
        mask_all = mask if mask_all is None else mask_all & mask
    out["blades_used"] = mask_all if mask_all is not None else np.zeros(beta.shape[0], np.int64)
    return out


def blades_from_tpp(coef: Array, psi_k: Array) -> Array:
    """Inverse of (mbc. 1): per-blade values from ``(·_0, ·_1c, ·_1s, ·_d)``, shape (n, N)."""
    A = basis(psi_k, coef.shape[1] == 4 and psi_k.shape[1] == 4)
    c = np.where(np.isfinite(coef), coef, 0.0)[:, : A.shape[-1]]
    return np.einsum("nkp,np->nk", A, c)


def rebuild_blades(values: Array, psi_k: Array) -> Array:
    """Every blade's angle from the *other* blades' fit at once (n, N): column k − 1 is
    :func:`rebuild_blade` of blade k, all N leave-one-out fits in one
    :func:`fit_coefficients` over the N·n stacked rows (the real-time stream's θ prior,
    one call per block instead of one per blade). For four blades at the ICD's
    azimuths, a quarter turn apart, the fit through three is exact and
    ``·_k + ·_{k+2} = 2·_0 = ·_{k+1} + ·_{k+3}``: blade k's is ``·_{k+1} + ·_{k+3} −
    ·_{k+2}``, NaN where one of them or the azimuth is, as the fit's."""
    n, N = values.shape
    if N == 4:
        out = (np.roll(values, -1, axis=1) + np.roll(values, -3, axis=1)
               - np.roll(values, -2, axis=1))
        return np.where(np.isfinite(psi_k), out, np.nan)
    others = np.repeat(values[None], N, axis=0)  # (N, n, N): blade k's rows without it
    others[np.arange(N), :, np.arange(N)] = np.nan
    coef, _ = fit_coefficients(others.reshape(N * n, N), np.tile(psi_k, (N, 1)))
    coef = coef.reshape(N, n, 4)
    c = psi_k.T
    return (coef[..., 0] + coef[..., 1] * np.cos(c) + coef[..., 2] * np.sin(c)).T


def rebuild_blade(values: Array, psi_k: Array, k: int, offset: float = 0.0,
                  weights: Array | None = None) -> Array:
    """Blade k's angle from the *other* blades' multi-blade fit (issue "Redundancy").

    ``·_k = ·_0 + ·_1c cos ψ_k + ·_1s sin ψ_k + offset``, with (·_0, ·_1c, ·_1s) fitted
    to the other blades at each sample (mbc. 1, least squares, at least 3 of them).
    ``offset`` is the blade's own track offset from that fit, measured where every blade
    is valid. Returns NaN where fewer than 3 other blades are valid.

    Parameters
    ----------
    values, psi_k : ndarray, shape (n, N)
    k : int
        Blade number, 1-based.
    weights : ndarray, shape (n, N), optional
        Inverse variances of ``values`` (default: equal).
    """
    others = values.copy()
    others[:, k - 1] = np.nan
    coef, _ = fit_coefficients(others, psi_k, weights=weights)
    c = psi_k[:, k - 1]
    return coef[:, 0] + coef[:, 1] * np.cos(c) + coef[:, 2] * np.sin(c) + offset
