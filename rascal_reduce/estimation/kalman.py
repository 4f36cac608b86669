"""Steady-state Kalman filter and Rauch–Tung–Striebel smoother as LTI filters.

``docs/estimation.md`` §5 gives the derivation. Each decoupled block is the seed paper's
eq. 2 for one axis, a triple integrator driven by white jerk:

    x = [α, α̇, α̈],   x_{k+1} = F x_k + w_k,   z_k = H x_k + v_k              (est. 5.1)

The model is time-invariant, because ``measurements.py`` moves every time-varying
coefficient (Ω, θ, hub force) into the measurement transform. The optimal gain is
therefore the steady-state gain of the discrete algebraic Riccati equation, as in the
paper, and the filter is an LTI system:

    x_k = A x_{k−1} + K z_k,   A = (I − K H) F                               (est. 5.3)

The RTS smoother with steady-state covariances is LTI too, run backwards in time:

    x^s_k = C x^s_{k+1} + (I − C F) x_k,   C = P F' P⁻¹_pred                   (est. 5.5)

Both recursions are evaluated in modal coordinates (``A = V Λ V⁻¹``): one complex
first-order ``scipy.signal.lfilter`` per mode, with no Python loop per sample.
Measurement availability may change along the record (a failed sensor, a dropout). Each
run of constant availability gets its own steady-state gain, and the state is carried
across the boundaries: the filter is gain-scheduled.

Index convention (``style.md`` §4): ``F`` maps step k to k+1. ``x[k]`` is the filtered
estimate after the measurement at step k.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from rascal_reduce.core.arrays import rows_any

Array = NDArray[Any]  # float64 arrays; dtype left to numpy


def jerk_model(dt_s: float, q: float) -> tuple[Array, Array]:
    """Exact discretisation of the triple integrator driven by white jerk (est. 5.2).

    Parameters
    ----------
    dt_s : float
        Step, s.
    q : float
        Jerk power spectral density, (rad/s³)²/Hz.

    Returns
    -------
    F, Q : ndarray, shape (3, 3)
    """
    h = dt_s
    F = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    # Q = q ∫ e^{A s} b b' e^{A' s} ds, b = (0, 0, 1)                       (est. 5.2)
    Q = q * np.array([[h**5 / 20, h**4 / 8, h**3 / 6],
                      [h**4 / 8, h**3 / 3, h**2 / 2],
                      [h**3 / 6, h**2 / 2, h]])
    return F, Q


@dataclass(frozen=True)
class SteadyState:
    """Steady-state quantities of one (F, Q, H, R).

    Attributes
    ----------
    K : ndarray, shape (3, m)
        Filter gain ``K = P_pred H' S⁻¹`` (not the predictor gain ``F K``).
    P_pred, P_filt, P_smooth : ndarray, shape (3, 3)
        A-priori, a-posteriori and smoothed covariances.
    S : ndarray, shape (m, m)
        Innovation covariance.
    C : ndarray, shape (3, 3)
        RTS gain.
    A : ndarray, shape (3, 3)
        Closed-loop filter matrix ``(I − K H) F``.
    """

    K: Array
    P_pred: Array
    P_filt: Array
    P_smooth: Array
    S: Array
    C: Array
    A: Array


def steady_state(F: Array, Q: Array, H: Array, R: Array) -> SteadyState:
    """Solve the DARE and derive gain, covariances and RTS gain (est. 5.3–5.6)."""
    n = F.shape[0]
    if H.shape[0] == 0:  # no measurement: prediction only; covariance grows without bound
        inf = np.full((n, n), np.inf)
        return SteadyState(np.zeros((n, 0)), inf, inf, inf, np.zeros((0, 0)), F * 0 + np.eye(n),
                           F.copy())
    # P = F P F' − F P H' (H P H' + R)⁻¹ H P F' + Q  (a-priori form)        (est. 5.4)
    P = linalg.solve_discrete_are(F.T, H.T, Q, R)
    P = 0.5 * (P + P.T)
    S = H @ P @ H.T + R
    # K = P H' S⁻¹                                                           (est. 5.3)
    K = linalg.solve(S, H @ P, assume_a="pos").T
    IKH = np.eye(n) - K @ H
    # Joseph form: P_f = (I − KH) P (I − KH)' + K R K'
    P_f = IKH @ P @ IKH.T + K @ R @ K.T
    # C = P_f F' P⁻¹                                                         (est. 5.5)
    C = linalg.solve(P, F @ P_f, assume_a="pos").T
    # P_s = P_f + C (P_s − P) C'  ⇒  P_s − C P_s C' = P_f − C P C'            (est. 5.6)
    P_s = _stein(C, P_f - C @ P @ C.T)
    return SteadyState(K, P, P_f, 0.5 * (P_s + P_s.T), S, C, IKH @ F)


def rows_times(X: Array, M: Array) -> Array:
    """``X @ M.T`` for tall X (n, a) and small M (b, a); zeros when ``a == 0``."""
    if M.shape[1] == 0:  # no measurement rows: nothing to add
        return np.zeros((X.shape[0], M.shape[0]))
    return X @ M.T


def _stein(A: Array, X: Array, max_iter: int = 64) -> Array:
    """Solve ``P − A P A' = X`` by doubling (Smith's method), for spectral radius < 1.

    ``scipy.linalg.solve_discrete_lyapunov`` works through ``I − A ⊗ A``, which is nearly
    singular when A has poles near 1 (a smoother at a high sample rate). Doubling sums the
    series ``Σ A^j X A'^j`` in ``log₂`` steps and stays accurate there.
    """
    P = X.copy()
    Ak = A.copy()
    for _ in range(max_iter):
        step = Ak @ P @ Ak.T
        P = P + step
        Ak = Ak @ Ak
        if np.max(np.abs(step)) <= 1e-16 * max(np.max(np.abs(P)), 1e-300):
            break
    return P


def _modal_recursion(M: Array, u: Array, x0: Array) -> Array:
    """``x_k = M x_{k−1} + u_k`` for k = 0..n−1, with ``x_{−1} = x0``; u shape (n, 3).

    In modal coordinates ``y = V⁻¹ x`` each mode is a first-order IIR,
    ``y_k = λ y_{k−1} + w_k``, run by ``scipy.signal.lfilter``. A real mode is filtered in
    real arithmetic. A complex-conjugate pair is filtered once, because its two modes
    contribute ``2 Re(v y)`` together. The projections in and out of modal coordinates
    are real matrix products: ``W = u Pᵢₙᵀ`` with a row per real mode and two (the real
    and imaginary parts of ``V⁻¹``'s row) per pair, and ``x = Y Pₒᵤₜ``.
    """
    lam, V = np.linalg.eig(M)
    if np.linalg.cond(V) > 1e8:  # near-defective: the modal form is ill-conditioned
        return _scan_recursion(M, u, x0)
    Vinv = np.linalg.inv(V)
    y0 = Vinv @ x0
    p_in: list[Array] = []
    p_out: list[Array] = []
    modes: list[tuple[int, bool]] = []  # (eigenvalue index, complex pair?)
    done = np.zeros(lam.size, dtype=bool)
    for j, lj in enumerate(lam):
        if done[j]:
            continue
        done[j] = True
        if abs(lj.imag) < 1e-14 * max(1.0, abs(lj)):
            p_in.append(Vinv[j].real)
            p_out.append(V[:, j].real)
            modes.append((j, False))
        else:
            pair = np.flatnonzero(~done & np.isclose(lam, np.conj(lj)))
            if pair.size == 0:  # pragma: no cover - eig returns conjugate pairs for real M
                raise RuntimeError("complex eigenvalue without its conjugate")
            done[pair[0]] = True
            # y = y_r + i y_i adds 2 Re(v y) = 2 v_r y_r − 2 v_i y_i
            p_in += [Vinv[j].real, Vinv[j].imag]
            p_out += [2.0 * V[:, j].real, -2.0 * V[:, j].imag]
            modes.append((j, True))
    W = u @ np.array(p_in).T
    Y = np.empty_like(W)
    c = 0
    for j, pair_ in modes:
        lj = lam[j]
        if pair_:
            yj = signal.lfilter([1.0], [1.0, -lj], W[:, c] + 1j * W[:, c + 1],
                                zi=np.array([lj * y0[j]]))[0]
            Y[:, c], Y[:, c + 1] = yj.real, yj.imag
            c += 2
        else:
            Y[:, c] = signal.lfilter([1.0], [1.0, -lj.real], W[:, c],
                                     zi=np.array([lj.real * y0[j].real]))[0]
            c += 1
    return Y @ np.array(p_out)


def _scan_recursion(M: Array, u: Array, x0: Array) -> Array:
    """The same recursion by a vectorised prefix scan (Hillis–Steele), O(n log n).

    Used when ``M`` is close to defective, where the modal form is ill-conditioned.
    """
    y = np.vstack([np.asarray(x0, float)[None, :], u])
    P = M.copy()
    d = 1
    while d < y.shape[0]:
        # y_k += M^d y_{k−d}: after step j, y_k sums the last 2^j terms
        y[d:] = y[d:] + y[:-d] @ P.T
        P = P @ P
        d *= 2
    return y[1:]


@dataclass(frozen=True)
class FilterResult:
    """Output of :func:`run_filter`.

    Attributes
    ----------
    x : ndarray, shape (n, 3)
        Filtered (a-posteriori) state.
    segments : list of (start, stop, mask)
        Runs of constant measurement availability, ``mask`` of shape (m,).
    x_pred : ndarray, shape (n, 3)
        Predicted (a-priori) state ``F x_{k−1}`` (computed when first read).
    innovation : ndarray, shape (n, m)
        ``z_k − H x_pred,k``; NaN where the measurement was unavailable (computed when
        first read: the smoother needs neither, the likelihood both).
    """

    x: Array
    segments: list[tuple[int, int, tuple[bool, ...]]]
    F: Array
    H: Array
    z: Array
    x0: Array

    def is_break(self, a: int, b: int, mask: tuple[bool, ...]) -> bool:
        """Run ``[a, b)`` is a break: no measurement, and not estimated (NaN, see
        :func:`run_filter`'s ``max_blind``)."""
        return not any(mask) and bool(np.isnan(self.x[a:b]).all())

    @cached_property
    def x_pred(self) -> Array:
        x_pred = np.empty_like(self.x)
        x_pred[0] = self.F @ self.x0
        x_pred[1:] = rows_times(self.x[:-1], self.F)
        return x_pred

    @cached_property
    def innovation(self) -> Array:
        return self.z - rows_times(self.x_pred, self.H)


@dataclass(frozen=True)
class SmootherResult:
    """Output of :func:`rts_smooth`: the smoothed state x, shape (n, 3), and the
    steady-state covariance of each run, ``(start, stop, P_smooth)``; :attr:`P` expands
    it per sample, shape (n, 3, 3)."""

    x: Array
    P_runs: list[tuple[int, int, Array]]

    @property
    def P(self) -> Array:
        P = np.empty((self.x.shape[0], 3, 3))
        for a, b, Pr in self.P_runs:
            P[a:b] = Pr
        return P


@lru_cache(maxsize=256)
def _cached_steady_state(key: tuple) -> SteadyState:
    F, Q, H, R, mask = key[0], key[1], key[2], key[3], key[4]
    F, Q, H, R = (np.array(a) for a in (F, Q, H, R))
    sel = np.array(mask, bool)
    return steady_state(F, Q, H[sel], R[np.ix_(sel, sel)])


def _key(F: Array, Q: Array, H: Array, R: Array, mask: tuple[bool, ...]) -> tuple:
    def t(a: Array) -> tuple:
        return tuple(map(tuple, np.asarray(a).tolist()))

    return (t(F), t(Q), t(H), t(R), mask)


def gains(F: Array, Q: Array, H: Array, R: Array, mask: tuple[bool, ...]) -> SteadyState:
    """Steady state for the measurement rows selected by ``mask`` (cached)."""
    return _cached_steady_state(_key(F, Q, H, R, mask))


def availability_runs(avail: NDArray[np.bool_]) -> list[tuple[int, int, tuple[bool, ...]]]:
    """Runs of constant availability: ``[(start, stop, mask), …]`` covering all samples."""
    n = avail.shape[0]
    if n == 0:
        return []
    change = np.flatnonzero(rows_any(avail[1:] != avail[:-1])) + 1
    starts = np.r_[0, change]
    stops = np.r_[change, n]
    return [(int(a), int(b), tuple(bool(v) for v in avail[a])) for a, b in zip(starts, stops,
                                                                               strict=True)]


def runs_sigma(P_runs: list[tuple[int, int, Array]], n: int) -> Array:
    """Per-sample 1-σ of the three states, shape (n, 3), from per-run covariances
    (:attr:`SmootherResult.P_runs`, :func:`filter_P_runs`).

    A short run without any measurement (a prediction, infinite steady state) takes the
    larger σ of the runs next to it: it is at most ``MAX_BLIND_SAMPLES`` long, over which
    the jerk model's growth is negligible against the neighbours' σ. A break stays NaN.
    """
    diag = [np.sqrt(np.diag(P)) for _, _, P in P_runs]
    sig = np.full((n, 3), np.nan)
    order = sorted(range(len(P_runs)), key=lambda i: P_runs[i][0])
    for j, i in enumerate(order):
        a, b, _ = P_runs[i]
        d = diag[i]
        if np.isinf(d).any():
            near = [diag[order[m]] for m in (j - 1, j + 1)
                    if 0 <= m < len(order) and np.isfinite(diag[order[m]]).all()]
            d = np.max(near, axis=0) if near else np.full(3, np.nan)
        sig[a:b] = d
    return sig


def filter_P_runs(fr: FilterResult, Q: Array, R: Array) -> list[tuple[int, int, Array]]:
    """The filter's a-posteriori steady-state covariance of each run of ``fr`` (est. 5.4,
    Joseph form): ``(start, stop, P_filt)``; NaN over a break."""
    out = []
    for a, b, mask in fr.segments:
        if fr.is_break(a, b, mask):
            out.append((a, b, np.full((3, 3), np.nan)))
        else:
            out.append((a, b, gains(fr.F, Q, fr.H, R, mask).P_filt))
    return out


def run_filter(F: Array, Q: Array, H: Array, R: Array, z: Array, x0: Array,
               max_blind: int | None = None,
               reinit: Callable[[Array], Array] | None = None) -> FilterResult:
    """Gain-scheduled steady-state Kalman filter over measurements ``z`` (est. 5.3).

    Parameters
    ----------
    F, Q : ndarray, shape (3, 3)
    H : ndarray, shape (m, 3)
    R : ndarray, shape (m, m)
    z : ndarray, shape (n, m)
        Measurements; NaN where unavailable at that step.
    x0 : ndarray, shape (3,)
        State before the first step (``x_{−1}``).
    max_blind : int, optional
        A run without any measurement longer than this is a *break*: the prediction
        across it is not trusted, and the filter restarts after it from
        ``reinit(z_after)`` (a fresh initial state from the measurements that follow).
    """
    n = z.shape[0]
    avail = np.isfinite(z)
    x = np.empty((n, F.shape[0]))
    prev = np.asarray(x0, float)
    runs = availability_runs(avail)
    broken = False
    for a, b, mask in runs:
        if max_blind is not None and not any(mask) and b - a > max_blind:
            x[a:b] = np.nan
            broken = True
            continue
        if broken and reinit is not None:
            prev = reinit(z[a:])
            broken = False
        ss = gains(F, Q, H, R, mask)
        sel = np.array(mask, bool)
        zz = z[a:b][:, sel]
        # x_k = (I − K H) F x_{k−1} + K z_k                                   (est. 5.3)
        x[a:b] = _modal_recursion(ss.A, rows_times(zz, ss.K), prev)
        prev = x[b - 1]
    return FilterResult(x, runs, F, H, z, np.asarray(x0, float))


def rts_smooth(F: Array, Q: Array, H: Array, R: Array, fr: FilterResult) -> SmootherResult:
    """Steady-state RTS smoother over a filter result (est. 5.5), run backwards.

    ``x^s_{n−1} = x_{n−1}``; then for k = n−2 … 0,
    ``x^s_k = C_k x^s_{k+1} + (I − C_k F) x_k`` with the steady-state C of the run holding
    step k. In a run without any measurement, ``C = F⁻¹``: the state is carried back from
    the far side of the gap.
    """
    n = fr.x.shape[0]
    xs = np.empty_like(fr.x)
    Ps: list[tuple[int, int, Array]] = []
    xs[n - 1] = fr.x[n - 1]
    nxt = xs[n - 1]
    I3 = np.eye(3)
    for a, b, mask in reversed(fr.segments):
        if fr.is_break(a, b, mask):
            # a break (see run_filter): smooth what precedes it as the end of a record
            xs[a:b] = np.nan
            Ps.append((a, b, np.full((3, 3), np.nan)))
            if a > 0:
                xs[a - 1] = fr.x[a - 1]
                nxt = fr.x[a - 1]
            continue
        ss = gains(F, Q, H, R, mask)
        Ps.append((a, b, ss.P_smooth))
        C = ss.C if any(mask) else np.linalg.inv(F)
        hi = b if (b < n and not np.isnan(xs[b]).all()) else b - 1
        if hi > a:
            # x^s_k = C x^s_{k+1} + (I − C F) x_k                             (est. 5.5)
            u = rows_times(fr.x[a:hi], I3 - C @ F)
            xs[a:hi] = _modal_recursion(C, u[::-1], nxt)[::-1]
        nxt = xs[a]
    return SmootherResult(xs, Ps)


def log_likelihood(fr: FilterResult, F: Array, Q: Array, H: Array, R: Array,
                   skip: int = 0) -> float:
    """Innovation log-likelihood ``−½ Σ (eᵀ S⁻¹ e + log det S + m log 2π)`` (est. 6.2)."""
    total = 0.0
    for a, b, mask in fr.segments:
        if not any(mask):
            continue
        a = max(a, skip)
        if a >= b:
            continue
        ss = gains(F, Q, H, R, mask)
        sel = np.array(mask, bool)
        e = fr.innovation[a:b][:, sel]
        Sinv = np.linalg.inv(ss.S)
        m = int(sel.sum())
        quad = np.einsum("ki,ij,kj->k", e, Sinv, e)
        total += -0.5 * float(np.sum(quad) + (b - a) * (np.linalg.slogdet(ss.S)[1]
                                                         + m * np.log(2 * np.pi)))
    return total
