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


def van_loan(A: Array, GQG: Array, dt_s: float) -> tuple[Array, Array]:
    """Exact discretisation of ``ẋ = A x + w``, ``E[w wᵀ] = GQG δ``, over ``dt_s``: the
    transition F and the process noise Q, by Van Loan's method (one
    ``scipy.linalg.expm`` of the block matrix ``[[−A, GQG], [0, Aᵀ]]``)."""
    d = A.shape[0]
    M = np.zeros((2 * d, 2 * d))
    M[:d, :d] = -A
    M[:d, d:] = GQG
    M[d:, d:] = A.T
    E = linalg.expm(M * dt_s)
    F = E[d:, d:].T
    Q = F @ E[:d, d:]
    return F, 0.5 * (Q + Q.T)


def periodic_jerk_model(dt_s: float, q: float, omega_rad_s: float) -> tuple[Array, Array]:
    """Exact discretisation of the jerk model that predicts the 1/rev (est. 13.5c):

        d/dt α̈ = −Ω² α̇ + w,   E[w(t) w(s)] = q δ(t − s)                      (est. 13.5c)

    in the state ``[α, α̇, α̈]`` of :func:`jerk_model`, which it is at Ω = 0. Its free
    motion is ``a + b cos Ωt + c sin Ωt``: a constant and the 1/rev are carried without
    noise, so ``q`` is the density of what is neither (the manoeuvre, the higher
    harmonics). F and Q by Van Loan's method (:func:`van_loan`).

    Parameters
    ----------
    dt_s : float
        Step, s.
    q : float
        Spectral density of the driving noise, (rad/s³)²/Hz.
    omega_rad_s : float
        The rotor's speed, rad/s (only Ω² enters).

    Returns
    -------
    F, Q : ndarray, shape (3, 3)
    """
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -omega_rad_s**2, 0.0]])
    GQG = np.zeros((3, 3))
    GQG[2, 2] = q  # G = (0, 0, 1)
    return van_loan(A, GQG, dt_s)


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


def filter_steady_state(F: Array, Q: Array, H: Array, R: Array
                        ) -> tuple[Array, Array, Array, Array, Array]:
    """The forward filter's half of est. 5.3–5.4: gain ``K``, a-priori ``P``, a-posteriori
    ``P_f`` (Joseph form), innovation covariance ``S`` and ``I − K H``. Needs no ``P⁻¹``
    (the smoother's gain does): a state the measurements do not see may leave P singular."""
    # P = F P F' − F P H' (H P H' + R)⁻¹ H P F' + Q  (a-priori form)        (est. 5.4)
    P = linalg.solve_discrete_are(F.T, H.T, Q, R)
    P = 0.5 * (P + P.T)
    S = H @ P @ H.T + R
    # K = P H' S⁻¹                                                           (est. 5.3)
    K = linalg.solve(S, H @ P, assume_a="pos").T
    IKH = np.eye(F.shape[0]) - K @ H
    # Joseph form: P_f = (I − KH) P (I − KH)' + K R K'
    P_f = IKH @ P @ IKH.T + K @ R @ K.T
    return K, P, P_f, S, IKH


def steady_state(F: Array, Q: Array, H: Array, R: Array) -> SteadyState:
    """Solve the DARE and derive gain, covariances and RTS gain (est. 5.3–5.6)."""
    n = F.shape[0]
    if H.shape[0] == 0:  # no measurement: prediction only; covariance grows without bound
        inf = np.full((n, n), np.inf)
        return SteadyState(np.zeros((n, 0)), inf, inf, inf, np.zeros((0, 0)), F * 0 + np.eye(n),
                           F.copy())
    K, P, P_f, S, IKH = filter_steady_state(F, Q, H, R)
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


#: up to this many runs, :func:`segmented_recursion` filters them in turn (one pass of
#: the modal filters each, the decomposition cached) rather than all at once (two passes)
SEQUENTIAL_SEGMENTS = 16


@dataclass(frozen=True)
class _Modal:
    """What the recursion ``x_k = M x_{k−1} + u_k`` needs of one M, made once per M.

    ``lam`` the eigenvalues kept (one per real mode, one per conjugate pair), ``pair``
    whether each is a pair, ``p_in`` (r, 3) and ``p_out`` (r, 3) the real projections into
    and out of modal coordinates (two rows per pair), ``Vinv`` the inverse eigenvector
    matrix; ``None`` for a near-defective M."""

    lam: Array | None
    pair: tuple[bool, ...]
    p_in: Array | None
    p_out: Array | None
    Vinv: Array | None
    lam_all: Array | None = None  # every eigenvalue, and V and V⁻¹ whole: M^n = V Λⁿ V⁻¹
    V_all: Array | None = None
    Vinv_all: Array | None = None


def _matrix_key(M: Array) -> bytes:
    """M's bytes, the key of its cached decomposition (:func:`_modal_of`)."""
    return np.ascontiguousarray(M, dtype=np.float64).tobytes()


@lru_cache(maxsize=256)
def _modal_of(key: bytes, n: int) -> _Modal:
    M = np.frombuffer(key, dtype=np.float64).reshape(n, n)
    lam, V = np.linalg.eig(M)
    if np.linalg.cond(V) > 1e8:  # near-defective: the modal form is ill-conditioned
        return _Modal(None, (), None, None, None)
    Vinv = np.linalg.inv(V)
    p_in: list[Array] = []
    p_out: list[Array] = []
    keep: list[int] = []
    pair: list[bool] = []
    done = np.zeros(lam.size, dtype=bool)
    for j, lj in enumerate(lam):
        if done[j]:
            continue
        done[j] = True
        if abs(lj.imag) < 1e-14 * max(1.0, abs(lj)):
            p_in.append(Vinv[j].real)
            p_out.append(V[:, j].real)
            keep.append(j)
            pair.append(False)
        else:
            other = np.flatnonzero(~done & np.isclose(lam, np.conj(lj)))
            if other.size == 0:  # pragma: no cover - eig returns conjugate pairs for real M
                raise RuntimeError("complex eigenvalue without its conjugate")
            done[other[0]] = True
            # y = y_r + i y_i adds 2 Re(v y) = 2 v_r y_r − 2 v_i y_i
            p_in += [Vinv[j].real, Vinv[j].imag]
            p_out += [2.0 * V[:, j].real, -2.0 * V[:, j].imag]
            keep.append(j)
            pair.append(True)
    return _Modal(lam[keep], tuple(pair), np.array(p_in), np.array(p_out), Vinv[keep],
                  lam, V, Vinv)


def _modal_recursion(M: Array, u: Array, x0: Array) -> Array:
    """``x_k = M x_{k−1} + u_k`` for k = 0..n−1, with ``x_{−1} = x0``; u shape (n, 3).

    In modal coordinates ``y = V⁻¹ x`` each mode is a first-order IIR,
    ``y_k = λ y_{k−1} + w_k``, run by ``scipy.signal.lfilter``. A real mode is filtered in
    real arithmetic. A complex-conjugate pair is filtered once, because its two modes
    contribute ``2 Re(v y)`` together. The projections in and out of modal coordinates
    are real matrix products: ``W = u Pᵢₙᵀ`` with a row per real mode and two (the real
    and imaginary parts of ``V⁻¹``'s row) per pair, and ``x = Y Pₒᵤₜ``.

    The decomposition is made once per M (:func:`_modal_of`): a flight's runs of
    measurement availability use a few dozen distinct matrices, tens of thousands of
    times.
    """
    md = _modal_of(_matrix_key(M), M.shape[0])
    if md.lam is None:
        return _scan_recursion(M, u, x0)
    assert md.p_in is not None and md.p_out is not None and md.Vinv is not None
    y0 = md.Vinv @ x0
    W = u @ md.p_in.T
    Y = np.empty_like(W)
    c = 0
    for i, (lj, is_pair) in enumerate(zip(md.lam, md.pair, strict=True)):
        if is_pair:
            yj = signal.lfilter([1.0], [1.0, -lj], W[:, c] + 1j * W[:, c + 1],
                                zi=np.array([lj * y0[i]]))[0]
            Y[:, c], Y[:, c + 1] = yj.real, yj.imag
            c += 2
        else:
            Y[:, c] = signal.lfilter([1.0], [1.0, -lj.real], W[:, c],
                                     zi=np.array([lj.real * y0[i].real]))[0]
            c += 1
    return np.asarray(Y @ md.p_out)


@dataclass(frozen=True)
class Segment:
    """One run of :func:`segmented_recursion`: rows ``[start, stop)`` in processing order,
    the index of its matrix, and its start state (``None``: the previous segment's last
    row carries on)."""

    start: int
    stop: int
    matrix: int
    init: Array | None = None


@dataclass(frozen=True)
class Segments:
    """The segments of :func:`segmented_recursion` as arrays (no object per run): each
    one's rows ``[start, stop)``, its matrix, and the few given start states by index."""

    start: NDArray[np.int64]
    stop: NDArray[np.int64]
    matrix: NDArray[np.int64]
    init: dict[int, Array]

    @staticmethod
    def of(segs: list[Segment]) -> Segments:
        return Segments(np.array([sg.start for sg in segs], np.int64),
                        np.array([sg.stop for sg in segs], np.int64),
                        np.array([sg.matrix for sg in segs], np.int64),
                        {i: sg.init for i, sg in enumerate(segs) if sg.init is not None})

    def __len__(self) -> int:
        return int(self.start.size)


def segmented_recursion(mats: list[Array], segs: list[Segment] | Segments, u: Array,
                        x_start: Array, out: Array) -> None:
    """``x_k = M_s x_{k−1} + u_k`` over consecutive segments s of rows, each with its own
    matrix, written into ``out`` (n, d) on the segments' rows (est. 5.3, 5.5).

    The per-run set-up is the cost when a flight's availability changes every
    revolution: tens of thousands of runs, of a few dozen distinct matrices. So no work
    is done per run that numpy cannot do for all runs at once. Per matrix, its segments'
    rows are laid end to end and each mode's IIR runs over them twice:

    1. from rest: the response at each segment's last row, less what the rows before the
       segment carried into it, ``λ^len y[p − 1]``, is the segment's zero-state end
       ``z``; and ``A = M^len = V Λ^len V⁻¹`` is its transition;
    2. the start states of all segments follow from one prefix scan (Hillis–Steele) of
       the affine maps ``s_{i+1} = A_i s_i + z_i`` (or a given start state);
    3. again, with an input at each segment's first row that replaces what the layout
       carried in by the segment's own start state, ``λ (V⁻¹ s − y_prev)``: the solution.

    A near-defective matrix (``F`` itself, a prediction run) has no modal form: its
    segments take a segmented prefix scan instead (:func:`_segmented_scan`).
    """
    sa = segs if isinstance(segs, Segments) else Segments.of(segs)
    d = u.shape[1]
    R = len(sa)
    if R == 0:
        return
    if R <= SEQUENTIAL_SEGMENTS:  # a few long runs: each run's filters once, in turn
        prev = np.asarray(x_start, float)
        for i, (a, b, mi) in enumerate(zip(sa.start.tolist(), sa.stop.tolist(),
                                           sa.matrix.tolist(), strict=True)):
            prev = sa.init.get(i, prev)
            out[a:b] = _modal_recursion(mats[mi], u[a:b], prev)
            prev = out[b - 1]
        return
    starts = sa.start
    lens = sa.stop - starts
    mids = sa.matrix
    modal = [_modal_of(_matrix_key(M), M.shape[0]) for M in mats]
    A = np.empty((R, d, d))
    z_end = np.empty((R, d))
    groups = []
    for m, md in enumerate(modal):
        sel = np.flatnonzero(mids == m)
        if sel.size == 0:
            continue
        rows, _, first, pos = _laid_out(starts[sel], lens[sel])
        if md.lam is None or md.lam_all is None:  # near-defective: a segmented scan
            Z = _segmented_scan(mats[m], u[rows], pos)
            z_end[sel] = Z[first + lens[sel] - 1]
            for L in np.unique(lens[sel]):
                A[sel[lens[sel] == L]] = np.linalg.matrix_power(mats[m], int(L))
            groups.append((m, md, sel, (rows, first, pos)))
            continue
        assert md.p_in is not None and md.p_out is not None and md.V_all is not None
        assert md.Vinv_all is not None
        W = _modal_input(md, u[rows] @ md.p_in.T)
        Y = _iir(md, W)
        carried = np.where((first > 0)[:, None], Y[np.maximum(first - 1, 0)], 0.0)
        y_end = Y[first + lens[sel] - 1] - md.lam[None, :] ** lens[sel][:, None] * carried
        z_end[sel] = _modal_real(md, y_end) @ md.p_out
        power = md.lam_all[None, :] ** lens[sel][:, None]
        A[sel] = ((md.V_all[None, :, :] * power[:, None, :]) @ md.Vinv_all).real
        groups.append((m, md, sel, (rows, first, W)))
    # the start states: s_0 given, s_{i+1} = G_i s_i + g_i, by a prefix scan
    G = A.copy()
    g = z_end.copy()
    for i in sorted(i for i in sa.init if i >= 1):  # restarts: few
        G[i - 1] = 0.0
        g[i - 1] = sa.init[i]
    s0 = sa.init[0] if 0 in sa.init else np.asarray(x_start, float)
    step = 1
    while step < R:
        G_new = G.copy()
        g_new = g.copy()
        G_new[step:] = G[step:] @ G[:-step]
        g_new[step:] = (G[step:] @ g[:-step, :, None])[..., 0] + g[step:]
        G, g = G_new, g_new
        step *= 2
    s = np.empty((R, d))
    s[0] = s0
    s[1:] = G[:-1] @ s0 + g[:-1]
    e = (A @ s[:, :, None])[..., 0] + z_end  # each segment's true end state
    for m, md, sel, laid in groups:
        if md.lam is None:
            rows, first, pos = laid
            v = u[rows]
            v[first] += s[sel] @ mats[m].T  # the start state's step into each first row
            out[rows] = _segmented_scan(mats[m], v, pos)
            continue
        assert md.Vinv is not None and md.p_out is not None
        rows, first, W = laid
        y_start = s[sel] @ md.Vinv.T  # modal start states (segments, kept modes)
        y_prev = np.zeros_like(y_start)  # what the layout carries in: the previous end
        y_prev[1:] = e[sel[:-1]] @ md.Vinv.T
        W[first] += md.lam[None, :] * (y_start - y_prev)
        out[rows] = _modal_real(md, _iir(md, W)) @ md.p_out


def _segmented_scan(M: Array, u: Array, pos: Array) -> Array:
    """Zero-state ``y_k = M y_{k−1} + u_k`` of segments laid end to end (``pos`` each
    row's place in its segment), by a Hillis–Steele scan that never adds across a
    segment's start: O(n log L) for segments up to L long, no loop per row."""
    y = np.array(u, dtype=float)
    P = np.array(M, dtype=float)
    step = 1
    longest = int(pos.max()) + 1 if pos.size else 0
    while step < longest:
        add = y[:-step] @ P.T
        y[step:] += np.where((pos[step:] >= step)[:, None], add, 0.0)
        P = P @ P
        step *= 2
    return y


def _modal_input(md: _Modal, W: Array) -> Array:
    """The real projections ``u Pᵢₙᵀ`` as complex modal inputs (rows, kept modes)."""
    cols = []
    c = 0
    for is_pair in md.pair:
        cols.append(W[:, c] + 1j * W[:, c + 1] if is_pair else W[:, c] + 0j)
        c += 2 if is_pair else 1
    return np.column_stack(cols)


def _iir(md: _Modal, W: Array) -> Array:
    """Each column j of W through ``y_k = λ_j y_{k−1} + w_k`` from rest: a real mode in
    real arithmetic, a pair's mode in complex."""
    assert md.lam is not None
    Y = np.empty_like(W)
    for j, (lj, is_pair) in enumerate(zip(md.lam, md.pair, strict=True)):
        if is_pair:
            Y[:, j] = signal.lfilter([1.0], [1.0, -lj], W[:, j])
        else:
            Y[:, j] = signal.lfilter([1.0], [1.0, -lj.real], W[:, j].real)
    return Y


def _laid_out(starts: Array, lens: Array) -> tuple[Array, Array, Array, Array]:
    """Segments' rows laid end to end: the rows, each row's segment, each segment's first
    place in the layout, and each row's place k in its segment."""
    first = np.r_[0, np.cumsum(lens)[:-1]]
    seg_of = np.repeat(np.arange(lens.size), lens)
    pos = np.arange(int(lens.sum())) - first[seg_of]
    return starts[seg_of] + pos, seg_of, first, pos


def _modal_real(md: _Modal, y: Array) -> Array:
    """Complex modal values (rows, kept modes) to the real columns of ``p_out``: a real
    mode's value, a pair's real and imaginary parts."""
    cols = []
    for j, is_pair in enumerate(md.pair):
        if is_pair:
            cols += [y[:, j].real, y[:, j].imag]
        else:
            cols.append(y[:, j].real)
    return np.column_stack(cols)


def _scan_recursion(M: Array, u: Array, x0: Array) -> Array:
    """The same recursion by a vectorised prefix scan (Hillis–Steele), O(n log n): the
    one-segment case of :func:`_segmented_scan`, ``x0``'s step folded into the first row.
    Used when ``M`` is close to defective, where the modal form is ill-conditioned."""
    v = np.array(u, dtype=float)
    v[0] += M @ np.asarray(x0, float)
    return _segmented_scan(M, v, np.arange(v.shape[0]))


@dataclass(frozen=True)
class FilterResult:
    """Output of :func:`run_filter`.

    Attributes
    ----------
    x : ndarray, shape (n, 3)
        Filtered (a-posteriori) state.
    runs : Runs
        Runs of constant measurement availability; ``segments`` lists them as
        ``(start, stop, mask)``, ``mask`` of shape (m,).
    x_pred : ndarray, shape (n, 3)
        Predicted (a-priori) state ``F x_{k−1}`` (computed when first read).
    innovation : ndarray, shape (n, m)
        ``z_k − H x_pred,k``; NaN where the measurement was unavailable (computed when
        first read: the smoother needs neither, the likelihood both).
    """

    x: Array
    runs: Runs
    F: Array
    H: Array
    z: Array
    x0: Array

    @cached_property
    def segments(self) -> list[tuple[int, int, tuple[bool, ...]]]:
        """The runs as ``(start, stop, mask)`` tuples."""
        return self.runs.as_list()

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


def gain_table(F: Array, Q: Array, H: Array, R: Array) -> Callable[[tuple[bool, ...]], SteadyState]:
    """:func:`gains` of one model for any mask, the model's key made once: a flight's
    tens of thousands of runs of availability look up a few masks."""
    base = _key(F, Q, H, R, ())[:4]
    memo: dict[tuple[bool, ...], SteadyState] = {}

    def of(mask: tuple[bool, ...]) -> SteadyState:
        ss = memo.get(mask)
        if ss is None:
            ss = memo[mask] = _cached_steady_state(base + (mask,))
        return ss

    return of


@dataclass(frozen=True)
class Runs:
    """Runs of constant measurement availability as arrays: each run's rows
    ``[start, stop)`` and the index of its mask in ``masks`` (the distinct masks, in order
    of first appearance). No object per run: a flight whose availability changes every
    revolution has tens of thousands of runs of a few dozen masks."""

    start: NDArray[np.int64]
    stop: NDArray[np.int64]
    mask_id: NDArray[np.int64]
    masks: list[tuple[bool, ...]]

    @cached_property
    def row_mask(self) -> NDArray[np.int64]:
        """The index of every row's mask."""
        return np.repeat(self.mask_id, self.stop - self.start)

    def as_list(self) -> list[tuple[int, int, tuple[bool, ...]]]:
        return list(zip(self.start.tolist(), self.stop.tolist(),
                        map(self.masks.__getitem__, self.mask_id.tolist()), strict=True))


def mask_rows_of(row_mask: NDArray[np.int64], i: int, n_masks: int) -> Any:
    """The rows of mask ``i`` (:attr:`Runs.row_mask`): all of them, as a slice, when there is
    one mask. Selecting every row by a boolean index copies the arrays in and out; a
    chunk with steady availability has one mask, and those copies were a third of its
    filter's and smoother's time."""
    return slice(None) if n_masks == 1 else row_mask == i


def availability_runs(avail: NDArray[np.bool_]) -> list[tuple[int, int, tuple[bool, ...]]]:
    """Runs of constant availability: ``[(start, stop, mask), …]`` covering all samples."""
    return runs_of(avail).as_list()


def runs_of(avail: NDArray[np.bool_]) -> Runs:
    """:func:`availability_runs` as :class:`Runs`: one tuple per distinct mask, shared by
    its runs, and no Python statement per run."""
    n = avail.shape[0]
    if n == 0:
        e = np.zeros(0, np.int64)
        return Runs(e, e, e, [])
    change = np.flatnonzero(rows_any(avail[1:] != avail[:-1])) + 1
    starts = np.r_[0, change].astype(np.int64)
    stops = np.r_[change, n].astype(np.int64)
    first = avail[starts]
    if first.shape[1] <= 62:  # each mask as the bits of one integer
        codes = first.astype(np.int64) @ (1 << np.arange(first.shape[1], dtype=np.int64))
        _, at, which = np.unique(codes, return_index=True, return_inverse=True)
    else:
        _, at, which = np.unique(first, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(at)  # the masks in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    masks = [tuple(bool(v) for v in first[at[j]]) for j in order]
    return Runs(starts, stops, rank[np.ravel(which)].astype(np.int64), masks)


def runs_sigma(P_runs: list[tuple[int, int, Array]], n: int) -> Array:
    """Per-sample 1-σ of the three states, shape (n, 3), from per-run covariances
    (:attr:`SmootherResult.P_runs`, :func:`filter_P_runs`).

    A short run without any measurement (a prediction, infinite steady state) takes the
    larger σ of the runs next to it: it is at most ``MAX_BLIND_SAMPLES`` long, over which
    the jerk model's growth is negligible against the neighbours' σ. A break stays NaN.
    """
    if not P_runs:
        return np.full((n, 3), np.nan)
    a_of, b_of, P_of = zip(*P_runs, strict=True)
    order = np.argsort(np.array(a_of), kind="stable")
    starts = np.array(a_of)[order]
    stops = np.array(b_of)[order]
    # one σ per distinct covariance object: a flight's runs share a few dozen (the gain
    # table's), and equal ones give equal σ
    seen: dict[int, tuple[int, Array]] = {}
    for P in P_of:
        seen.setdefault(id(P), (len(seen), P))
    idx = {k: v[0] for k, v in seen.items()}
    which = np.fromiter(map(idx.__getitem__, map(id, P_of)), np.int64, len(P_of))[order]
    table = np.array([np.sqrt(np.diag(P))[:3] for _, P in seen.values()])  # (distinct, 3)
    d = table[which]  # (runs, 3)
    pred = np.isinf(d).any(axis=1)
    if pred.any():  # a prediction run takes the larger σ of its finite neighbours
        ok = np.isfinite(d).all(axis=1)
        left = np.where(np.r_[False, ok[:-1]][:, None], np.r_[d[:1] * np.nan, d[:-1]], np.nan)
        right = np.where(np.r_[ok[1:], False][:, None], np.r_[d[1:], d[:1] * np.nan], np.nan)
        with np.errstate(invalid="ignore"):
            near = np.fmax(left, right)
        d = np.where(pred[:, None], near, d)
    return _spread_runs(d, starts, stops, n)


def _spread_runs(d: Array, starts: Array, stops: Array, n: int) -> Array:
    """Per-run rows of ``d`` onto n rows (NaN on rows no run covers)."""
    sig = np.full((n, d.shape[1]), np.nan)
    rows, seg_of, _, _ = _laid_out(starts, stops - starts)
    sig[rows] = d[seg_of]
    return sig


def filter_P_runs(fr: FilterResult, Q: Array, R: Array) -> list[tuple[int, int, Array]]:
    """The filter's a-posteriori steady-state covariance of each run of ``fr`` (est. 5.4,
    Joseph form): ``(start, stop, P_filt)``; NaN over a break."""
    table = gain_table(fr.F, Q, fr.H, R)
    nan_P = np.full((3, 3), np.nan)
    return [(a, b, nan_P if fr.is_break(a, b, m) else table(m).P_filt)
            for a, b, m in fr.segments]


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
    x = np.full((n, F.shape[0]), np.nan)
    runs = runs_of(avail)
    table = gain_table(F, Q, H, R)
    starts, stops, ids, masks = runs.start, runs.stop, runs.mask_id, runs.masks
    # u_k = K z_k for every row, one product per mask                       (est. 5.3)
    u = np.zeros((n, F.shape[0]))
    for i, m in enumerate(masks):
        if any(m):
            rows = mask_rows_of(runs.row_mask, i, len(masks))
            sel = np.array(m, bool)
            u[rows] = rows_times(z[rows][:, sel], table(m).K)
    # a run without any measurement longer than max_blind is a break: NaN, and the filter
    # restarts after it from reinit (a break's neighbours are measurement runs)
    blind = np.array([not any(m) for m in masks], bool)[ids] if ids.size else \
        np.zeros(0, bool)
    brk = blind & (stops - starts > max_blind) if max_blind is not None else \
        np.zeros(ids.size, bool)
    keep = np.flatnonzero(~brk)
    place = np.cumsum(~brk) - 1  # each run's segment index
    init: dict[int, Array] = {}
    for j in np.flatnonzero(brk).tolist():
        if j + 1 < ids.size and reinit is not None:
            init[int(place[j + 1])] = reinit(z[int(starts[j + 1]):])
    segs = Segments(starts[keep], stops[keep], ids[keep], init)
    # x_k = (I − K H) F x_{k−1} + K z_k, run by run                          (est. 5.3)
    segmented_recursion([table(m).A for m in masks], segs, u, np.asarray(x0, float), x)
    return FilterResult(x, runs, F, H, z, np.asarray(x0, float))


def rts_smooth(F: Array, Q: Array, H: Array, R: Array, fr: FilterResult) -> SmootherResult:
    """Steady-state RTS smoother over a filter result (est. 5.5), run backwards.

    ``x^s_{n−1} = x_{n−1}``; then for k = n−2 … 0,
    ``x^s_k = C_k x^s_{k+1} + (I − C_k F) x_k`` with the steady-state C of the run holding
    step k. In a run without any measurement, ``C = F⁻¹``: the state is carried back from
    the far side of the gap.
    """
    n = fr.x.shape[0]
    d = F.shape[0]
    xs = np.full_like(fr.x, np.nan)
    I3 = np.eye(d)
    table = gain_table(F, Q, H, R)
    F_inv = np.linalg.inv(F)
    starts, stops, ids, masks = fr.runs.start, fr.runs.stop, fr.runs.mask_id, fr.runs.masks
    # per mask: C, and I − C F; in a run without any measurement C = F⁻¹
    back = [(table(m).C, I3 - table(m).C @ F) if any(m) else (F_inv, I3 - F_inv @ F)
            for m in masks]
    # the breaks (only a run without any measurement can be one), and the rows set
    # directly: the record's end, and the row before each break
    brk = np.zeros(ids.size, bool)
    for i, m in enumerate(masks):
        if not any(m):
            for j in np.flatnonzero(ids == i).tolist():
                brk[j] = fr.is_break(int(starts[j]), int(stops[j]), m)
    fixed = np.zeros(n + 1, bool)
    fixed[n - 1] = True
    fixed[starts[brk] - 1] = True
    fixed[-1] = False  # a break at the record's start sets no row
    # backwards in time, as segments of the reversed rows r = n − 1 − k
    u = np.zeros((n, d))
    for i, (_, ICF) in enumerate(back):
        rows = mask_rows_of(fr.runs.row_mask, i, len(masks))
        u[rows] = rows_times(fr.x[rows], ICF)
    u_rev = u[::-1]
    # each run that is not a break, last first: its rows recomputed, [a, hi)
    rev = np.flatnonzero(~brk)[::-1]
    a, b = starts[rev], stops[rev]
    hi = b - fixed[b - 1]
    kept = hi > a
    a, hi, mids = a[kept], hi[kept], ids[rev][kept]
    seg_start, seg_stop = n - hi, n - a
    # x^s_k = C x^s_{k+1} + (I − C F) x_k (est. 5.5); a segment that does not follow
    # the previous one (reversed row 0 is the record's end, set directly) starts from
    # the filtered state at its first row
    prev_stop = np.r_[1, seg_stop[:-1]]
    init = {int(j): fr.x[int(hi[j])] for j in np.flatnonzero(seg_start != prev_stop)}
    xs_rev = np.full_like(fr.x, np.nan)
    segmented_recursion([C for C, _ in back], Segments(seg_start, seg_stop, mids, init),
                        u_rev, fr.x[n - 1], xs_rev)
    xs[:] = xs_rev[::-1]
    rows_fixed = np.flatnonzero(fixed[:n])
    xs[rows_fixed] = fr.x[rows_fixed]
    # the steady-state covariance of each run, last first (NaN over a break)
    P_of = [table(m).P_smooth for m in masks]
    nan_P = np.full((d, d), np.nan)
    Ps = [(ra, rb, nan_P if bk else P_of[ri]) for ra, rb, ri, bk in zip(
        starts[::-1].tolist(), stops[::-1].tolist(), ids[::-1].tolist(), brk[::-1].tolist(),
        strict=True)]
    return SmootherResult(xs, Ps)


def log_likelihood(fr: FilterResult, F: Array, Q: Array, H: Array, R: Array,
                   skip: int = 0) -> float:
    """Innovation log-likelihood ``−½ Σ (eᵀ S⁻¹ e + log det S + m log 2π)`` (est. 6.2)."""
    table = gain_table(F, Q, H, R)
    masks = fr.runs.masks
    counted = np.arange(fr.x.shape[0]) >= skip
    total = 0.0
    for i, m in enumerate(masks):  # one sum per mask of availability
        if not any(m):
            continue
        rows: Any = slice(skip, None) if len(masks) == 1 else \
            (fr.runs.row_mask == i) & counted
        k = int(counted.sum()) if len(masks) == 1 else int(rows.sum())
        if k == 0:
            continue
        ss = table(m)
        sel = np.array(m, bool)
        e = fr.innovation[rows][:, sel]
        Sinv = np.linalg.inv(ss.S)
        quad = np.einsum("ki,ij,kj->k", e, Sinv, e)
        total += -0.5 * float(np.sum(quad) + k * (np.linalg.slogdet(ss.S)[1]
                                                  + int(sel.sum()) * np.log(2 * np.pi)))
    return total
