"""Export a reduction to CSV, MATLAB, MCAP (Foxglove) or one wide Parquet file.

The library call behind ``rascal-reduce export`` (``docs/export.md``). It reads the folder
that ``rascal-reduce run`` wrote (``blades.parquet``, ``tpp.parquet``, ``summary.json``,
``docs/outputs.md``), cuts a time window, optionally resamples, and writes one file
atomically (a temporary sibling, then one rename).

The stages are pure functions over arrays, with the I/O at the two ends:

* :func:`read_reduction` reads and checks the folder into a :class:`Reduction`;
* :func:`window_ns` and :func:`window_rows` turn ``--start/--end`` into a time span and
  a row slice;
* :func:`resample` low-passes (zero phase, NaN-aware) and interpolates onto a uniform
  grid: the anti-aliasing rule of ``docs/export.md`` §"Resampling", used by ``--rate``
  and by the MCAP plot topics;
* :func:`matlab_names` and :func:`matlab_value` map names and the summary to MATLAB;
* one writer per format. The MCAP export also reads ``health.parquet`` (:func:`read_health`)
  for its health topics, and writes its Foxglove layout beside it
  (``products/foxglove.py``, :func:`layout_output`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import re
import string
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from numpy.typing import NDArray

from rascal_reduce import __version__
from rascal_reduce.core.errors import InputError, OutputExistsError
from rascal_reduce.core.files import atomic_file, make_parent
from rascal_reduce.products.foxglove import (
    TPP_BLOCK_TOPIC,
    TPP_PLOT_TOPIC,
    blade_block_topic,
    blade_plot_topic,
    health_topic,
)

log = logging.getLogger(__name__)

Array = NDArray[Any]

#: the blades.parquet columns of the plot topics, in degrees: the angles, the laser-measured
#: flap and lag (figure 4), and the angles' 1-σ
PLOT_BLADE_COLUMNS = ("beta", "zeta", "theta", "laser_beta", "laser_zeta", "beta_sigma",
                      "zeta_sigma", "theta_sigma")
#: format -> file extension
FORMATS = {"csv": "csv", "mat": "mat", "mcap": "mcap", "parquet": "parquet"}
#: the files of a reduced folder that the export reads
INPUT_FILES = ("blades.parquet", "tpp.parquet", "summary.json")
#: anti-aliasing: low-pass corner as a fraction of the new sample rate
AA_FRACTION = 0.4
#: anti-aliasing Butterworth order (applied forwards and backwards: zero phase, the
#: magnitude squared: -6 dB at the corner, about -31 dB at the new Nyquist frequency)
AA_ORDER = 8
#: the MCAP scalar (plot) topics' default rate, Hz
MCAP_PLOT_RATE_HZ = 100.0
#: the Foxglove layout beside an MCAP export: ``<name>.layout.json``
LAYOUT_SUFFIX = ".layout.json"
#: the MCAP block topics' block length, ns (blocks on a fixed grid, as the flight log)
MCAP_BLOCK_NS = 50_000_000
#: MCAP chunk size (uncompressed), bytes
MCAP_CHUNK_BYTES = 1 << 20
#: blocks written per batch (one sort of that span's messages), 10 s
_MCAP_SEGMENT_BLOCKS = 200
#: MATLAB's ``namelengthmax``
MATLAB_NAME_MAX = 63
#: MATLAB's ``iskeyword`` list: not allowed as variable or field names
MATLAB_KEYWORDS = frozenset(
    "break case catch classdef continue else elseif end for function global if otherwise "
    "parfor persistent return spmd switch try while".split())
#: MAT variables the export writes besides the columns
MAT_RESERVED = ("t", "t_ns", "meta", "units")
#: the largest integer that a double holds exactly (MAT: integer columns become double)
_DOUBLE_EXACT = 1 << 53
#: CSV / Parquet columns the export writes before the data columns
TIME_COLUMNS = ("time_utc", "time_s", "t_ns")
#: the key of the export's own description inside the MAT ``meta`` struct
MAT_EXPORT_KEY = "rascal_export"
#: MCAP metadata record names; EXPORT_METADATA is also the Parquet schema metadata key
MCAP_SUMMARY_METADATA = "rascal.reduction"
EXPORT_METADATA = "rascal.export"
MCAP_FLIGHT_METADATA = "rascal.flight"
_CSV_BATCH_ROWS = 1 << 17
_BLADE_COLUMN = re.compile(r"^(?P<base>.+)_(?P<k>\d+)$")
_MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Reduction:
    """The reduced tables of one folder, joined on their common rows.

    Attributes
    ----------
    folder : Path
    t_ns : ndarray of int64, shape (n,)
        Row times, ns since the Unix epoch, strictly increasing.
    columns : dict of str to ndarray, shape (n,)
        The ``blades.parquet`` columns, then the ``tpp.parquet`` ones, ``t_ns`` left out;
        float64 or int64.
    blade_columns, tpp_columns : tuple of str
        Which columns came from which file, in file order.
    summary : dict
        ``summary.json``.
    """

    folder: Path
    t_ns: NDArray[np.int64]
    columns: dict[str, Array]
    blade_columns: tuple[str, ...]
    tpp_columns: tuple[str, ...]
    summary: dict[str, Any]

    @property
    def t0_ns(self) -> int:
        """The reduction's first row, ns since the epoch: the origin of ``time_s``."""
        return int(self.t_ns[0])


@dataclass(frozen=True)
class Rows:
    """Rows to write: sample times and the columns on them.

    Attributes
    ----------
    t_ns : ndarray of int64, shape (m,)
    columns : dict of str to ndarray, shape (m,)
    rate_hz : float or None
        The uniform rate after :func:`resample`; ``None`` for the reduction's own rows.
    cutoff_hz : float or None
        The anti-aliasing corner used, ``None`` when no low-pass was applied.
    """

    t_ns: NDArray[np.int64]
    columns: dict[str, Array]
    rate_hz: float | None = None
    cutoff_hz: float | None = None


#: angles stored wrapped to [0, 2π) (tpp.parquet's azimuth): resampled unwrapped, then
#: wrapped again, so that neither the low-pass nor the interpolation crosses a wrap
WRAPPED = frozenset({"psi_rad"})


def _unwrapped(x: Array) -> Array:
    """``x`` unwrapped along its finite samples (NaN stays NaN)."""
    y = np.array(x, dtype=np.float64)
    ok = np.isfinite(y)
    y[ok] = np.unwrap(y[ok])
    return y


def column_unit(name: str) -> str:
    """The unit of a reduced column (``docs/outputs.md``), from its name; ``""`` if unknown."""
    if name == "t_ns":
        return "ns since the Unix epoch"
    if name in ("time_s", "t"):
        return "s from the first row of the reduction"
    if name == "time_utc":
        return "ISO 8601, UTC"
    if name == "blades_used":
        return "bitmask: bit k-1 set when blade k entered the fit"
    if name == "psi_rad":
        return "rad"
    if name == "omega_rad_s":
        return "rad/s"
    if name.startswith("laser_"):  # the laser-measured angles (outputs.md)
        name = name[len("laser_"):]
    if not name.startswith(("beta", "zeta", "theta")):
        return ""
    if "_ddot" in name:
        return "rad/s^2"
    if "_dot" in name:
        return "rad/s"
    return "rad"


#: a physical unit as a column-name suffix (the CSV export's names)
_UNIT_SUFFIX = {"rad": "rad", "rad/s": "rad_s", "rad/s^2": "rad_s2"}


def csv_column_name(name: str) -> str:
    """A reduced column's name in the CSV export: with its unit as a suffix
    (``beta_1_rad``, ``beta_dot_1_rad_s``, ``zeta_ddot_3_rad_s2``), so that the numbers
    carry their unit out of the file; a name that ends in its unit already
    (``psi_rad``, ``omega_rad_s``) or has none (``blades_used``, the health codes)
    stays as it is (``docs/export.md``)."""
    suffix = _UNIT_SUFFIX.get(column_unit(name))
    if suffix is None or name.endswith("_" + suffix):
        return name
    return f"{name}_{suffix}"


# --------------------------------------------------------------------------- reading


def _read_table(path: Path) -> Any:
    """The Parquet file ``path`` as a pyarrow table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc})") from None


def _read_parquet(path: Path) -> dict[str, Array]:
    import pyarrow as pa

    if not path.is_file():
        raise InputError(f"{path.parent}: not a folder of reduced outputs (no {path.name})")
    table = _read_table(path)
    out: dict[str, Array] = {}
    for name in table.column_names:
        typ = table.schema.field(name).type
        if not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
            raise InputError(f"{path}: column {name!r} is {typ}, expected a number")
        col = table.column(name)
        if col.null_count:
            raise InputError(f"{path}: column {name!r} has {col.null_count} nulls "
                             "(the reduction writes NaN, never null)")
        arr = col.to_numpy()
        out[name] = arr.astype(np.float64 if arr.dtype.kind == "f" else np.int64, copy=False)
    if "t_ns" not in out or out["t_ns"].dtype != np.int64:
        raise InputError(f"{path}: no int64 column 't_ns'")
    return out


def read_reduction(folder: str | Path) -> Reduction:
    """Read and check a reduced folder (``docs/outputs.md``).

    Raises
    ------
    InputError
        No such folder, a missing or unreadable file, ``t_ns`` not strictly increasing,
        the two tables on different rows, no rows, or a column name in both tables.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of reduced outputs (no such directory)")
    for name in INPUT_FILES:
        if not (folder / name).is_file():
            raise InputError(f"{folder}: not a folder of reduced outputs (no {name})")
    blades = _read_parquet(folder / "blades.parquet")
    tpp = _read_parquet(folder / "tpp.parquet")
    t_ns = blades.pop("t_ns")
    t_tpp = tpp.pop("t_ns")
    if t_ns.size == 0:
        raise InputError(f"{folder / 'blades.parquet'}: no rows")
    if np.any(np.diff(t_ns) <= 0):
        i = int(np.flatnonzero(np.diff(t_ns) <= 0)[0]) + 1
        raise InputError(f"{folder / 'blades.parquet'}: t_ns does not increase at row {i}")
    if t_tpp.shape != t_ns.shape or not np.array_equal(t_tpp, t_ns):
        if t_tpp.shape != t_ns.shape:
            why = f"{t_tpp.size} rows, blades.parquet has {t_ns.size}"
        else:
            why = f"t_ns differs from blades.parquet at row {int(np.argmax(t_tpp != t_ns))}"
        raise InputError(f"{folder / 'tpp.parquet'}: {why}")
    both = sorted(set(blades) & set(tpp))
    if both:
        raise InputError(f"{folder / 'tpp.parquet'}: column {both[0]!r} is also in "
                         "blades.parquet")
    for name in (*blades, *tpp):
        if name in TIME_COLUMNS:
            raise InputError(f"{folder}: column {name!r} clashes with the export's time "
                             "column of that name")
    try:
        summary = orjson.loads((folder / "summary.json").read_bytes())
    except orjson.JSONDecodeError as exc:
        raise InputError(f"{folder / 'summary.json'}: not JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise InputError(f"{folder / 'summary.json'}: expected a JSON object")
    return Reduction(folder, t_ns, {**blades, **tpp}, tuple(blades), tuple(tpp), summary)


# --------------------------------------------------------------------------- window


def window_ns(t_ns: NDArray[np.int64], start_s: float | None, end_s: float | None
              ) -> tuple[int, int]:
    """``--start/--end`` (s from the first row, both optional) as ``(lo_ns, hi_ns)``,
    ns since the epoch, clipped to the reduction's first and last rows.

    Raises
    ------
    InputError
        A bound that is not finite, ``start_s >= end_s``, or no row in the window.
    """
    for opt, v in (("--start", start_s), ("--end", end_s)):
        if v is not None and not math.isfinite(v):
            raise InputError(f"{opt} {v}: expected a finite number of seconds")
    if start_s is not None and end_s is not None and start_s >= end_s:
        raise InputError(f"--start {start_s:g} s is not before --end {end_s:g} s")
    first, last = int(t_ns[0]), int(t_ns[-1])
    lo = first if start_s is None else max(first, first + round(start_s * 1e9))
    hi = last if end_s is None else min(last, first + round(end_s * 1e9))
    i0 = int(np.searchsorted(t_ns, lo))
    i1 = int(np.searchsorted(t_ns, hi, side="right"))
    if i1 <= i0:
        span = (last - first) * 1e-9
        a = "" if start_s is None else f"{start_s:g}"
        b = "" if end_s is None else f"{end_s:g}"
        raise InputError(f"--start/--end: the window [{a}, {b}] s holds no rows (the "
                         f"reduction spans 0 to {span:.3f} s)")
    return lo, hi


def window_rows(t_ns: NDArray[np.int64], lo_ns: int, hi_ns: int) -> slice:
    """The rows with ``lo_ns <= t_ns <= hi_ns``."""
    return slice(int(np.searchsorted(t_ns, lo_ns)),
                 int(np.searchsorted(t_ns, hi_ns, side="right")))


# --------------------------------------------------------------------------- resampling


def _min_stretch(sos: Array) -> int:
    """Shortest finite stretch that is low-passed: longer than the zero-phase filter's
    own odd-extension padding of ``3 (2 n_sections + 1)`` samples (``prefilter.filtfilt``)."""
    return 3 * (2 * sos.shape[0] + 1) + 1


def lowpass_nan_aware(x: Array, pf: Any) -> Array:
    """Zero-phase low-pass of each finite stretch of ``x`` on its own.

    NaN stays NaN and does not spread: the filter never runs across a NaN stretch. Each
    stretch is first extended at both ends by its odd reflection (point reflection about
    the end sample: value and slope continue) over the filter's settling length (at most
    the stretch's own length), so that its ends carry no start-up transient; then it is
    filtered forwards and backwards (``prefilter.filtfilt``) and cut back. A finite
    stretch shorter than :func:`_min_stretch` samples (too short to filter) becomes NaN.

    Parameters
    ----------
    x : ndarray, shape (n,)
    pf : rascal_reduce.estimation.prefilter.Prefilter
        An ``offline`` design.

    Returns
    -------
    ndarray, shape (n,)
    """
    from rascal_reduce.estimation.prefilter import filtfilt

    n_min = _min_stretch(pf.sos)
    finite = np.isfinite(x)
    if finite.all():
        starts, stops = np.array([0]), np.array([x.size])
    else:
        d = np.diff(np.concatenate([[0], finite.view(np.int8), [0]]))
        starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    y = np.full_like(x, np.nan)
    for a, b in zip(starts, stops, strict=True):
        n = int(b - a)
        if n < n_min:
            continue
        s = x[a:b]
        m = min(int(pf.settle_samples), n - 1)
        # odd extension: 2 s[0] - s[m..1], s, 2 s[-1] - s[-2..-m-1]
        ext = np.concatenate([2 * s[0] - s[m:0:-1], s, 2 * s[-1] - s[-2:-m - 2:-1]])
        y[a:b] = filtfilt(pf, ext)[m:m + n]
    return y


def _uniform_rows(t_ns: NDArray[np.int64], columns: Mapping[str, Array]
                  ) -> tuple[NDArray[np.int64], dict[str, Array]]:
    """Rows at scattered times onto a uniform grid at their own rate, at their true times
    (:func:`resample`, step 1): floats by ``align.interp_gapped`` (never across a gap),
    integers by the nearest row."""
    from rascal_reduce.estimation.align import MAX_GAP_PERIODS, interp_gapped, nominal_period_ns

    per = nominal_period_ns(t_ns)
    grid = t_ns[0] + np.rint(np.arange(int((t_ns[-1] - t_ns[0]) / per) + 1) * per
                             ).astype(np.int64)
    near = np.clip(np.searchsorted(t_ns, grid), 1, t_ns.size - 1)
    near -= (grid - t_ns[near - 1]) < (t_ns[near] - grid)
    out: dict[str, Array] = {}
    for name, x in columns.items():
        out[name] = x[near] if x.dtype.kind in "iu" else interp_gapped(
            t_ns, np.asarray(x, np.float64), grid, MAX_GAP_PERIODS * per)
    return grid, out


def resample_grid(lo_ns: int, hi_ns: int, t0_ns: int, rate_hz: float) -> NDArray[np.int64]:
    """The uniform grid ``t0_ns + round(k · 1e9 / rate_hz)``, k integer, within
    ``[lo_ns, hi_ns]``: the same instants whatever the window."""
    period_ns = 1e9 / rate_hz
    k_lo = math.floor((lo_ns - t0_ns) / period_ns) - 1
    k_hi = math.ceil((hi_ns - t0_ns) / period_ns) + 1
    k = np.arange(k_lo, k_hi + 1, dtype=np.float64)
    t = t0_ns + np.rint(k * period_ns).astype(np.int64)
    return t[(t >= lo_ns) & (t <= hi_ns)]


def resample(t_ns: NDArray[np.int64], columns: Mapping[str, Array], rate_hz: float,
             t0_ns: int, lo_ns: int, hi_ns: int) -> Rows:
    """Resample the columns onto a uniform ``rate_hz`` grid in ``[lo_ns, hi_ns]``,
    anti-aliased.

    The rule (``docs/export.md``):

    1. the source rate ``fs`` is ``1e9 / median(diff(t_ns))`` over the window's rows.
       Rows that are not uniform in time (a reduction on a scattered accelerometer clock,
       estimation.md §1.2) are first put, at their true times, on a uniform grid at their
       own rate by local cubic interpolation (``align.interp_gapped``): a filter must not
       take scattered samples for uniform ones;
    2. each float column is low-passed at ``fc = AA_FRACTION · rate_hz`` by an order-
       ``AA_ORDER`` Butterworth (second-order sections, ``fs`` in Hz), forwards and
       backwards (zero phase), each finite stretch on its own
       (:func:`lowpass_nan_aware`). The rows up to the filter's settling length beyond
       the window are filtered with it, so that a window's edges are not the filter's.
       When ``fc >= fs / 2`` (``rate_hz >= 1.25 fs``), there is nothing to remove and
       the low-pass is skipped;
    3. the grid is :func:`resample_grid` over the window, clipped to the reduction's
       first and last rows;
    4. each grid value is the linear interpolation between the two rows around it, and
       NaN if either is NaN (an instant on a row takes that row alone). Integer columns
       (``blades_used``) take the nearest row, the later on a tie, unfiltered.

    Parameters
    ----------
    t_ns : ndarray of int64, shape (n,)
        Row times, ns since the epoch, strictly increasing.
    columns : mapping of str to ndarray, shape (n,)
    rate_hz : float
    t0_ns : int
        The reduction's first row: the grid's origin.
    lo_ns, hi_ns : int
        The window, ns since the epoch.

    Returns
    -------
    Rows
        ``t_ns`` shape (m,) on the grid, and the columns on it.

    Raises
    ------
    InputError
        A rate that is not positive, a window of fewer than two rows, or no grid instant
        inside the window.
    """
    from rascal_reduce.estimation.prefilter import design

    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"--rate {rate_hz}: expected a positive number of Hz")
    lo_ns, hi_ns = max(lo_ns, int(t_ns[0])), min(hi_ns, int(t_ns[-1]))
    i0 = int(np.searchsorted(t_ns, lo_ns))
    i1 = int(np.searchsorted(t_ns, hi_ns, side="right"))
    if i1 - i0 < 2:
        raise InputError(f"--start/--end: the window holds {max(i1 - i0, 0)} row(s); "
                         "resampling (--rate, and the mcap plot topics) needs two")
    fs_hz = 1e9 / float(np.median(np.diff(t_ns[i0:i1])))
    t_grid = resample_grid(lo_ns, hi_ns, t0_ns, rate_hz)
    if t_grid.size == 0:
        raise InputError(f"--rate {rate_hz:g}: no {rate_hz:g}-Hz instant falls inside the "
                         "window; widen it or raise the rate")
    fc_hz = AA_FRACTION * rate_hz
    pf = design("offline", fs_hz, AA_ORDER, fc_hz) if fc_hz < 0.5 * fs_hz else None
    margin = 1 + (pf.settle_samples if pf is not None else 0)
    span = slice(max(0, i0 - margin), min(t_ns.size, i1 + margin))
    t_src = t_ns[span]
    src = {name: _unwrapped(col[span]) if name in WRAPPED else col[span]
           for name, col in columns.items()}
    d = np.diff(t_src)
    if d.size and np.max(np.abs(d - np.median(d))) > 1e-3 * np.median(d):
        t_src, src = _uniform_rows(t_src, src)
    # the rows around each grid instant: t_src[j] <= t < t_src[j + 1]
    j = np.clip(np.searchsorted(t_src, t_grid, side="right") - 1, 0, t_src.size - 2)
    w = (t_grid - t_src[j]).astype(np.float64) / (t_src[j + 1] - t_src[j])
    on_lo, on_hi = w == 0.0, w == 1.0
    out: dict[str, Array] = {}
    for name, x in src.items():
        if x.dtype.kind in "iu":
            out[name] = x[j + (w >= 0.5)]
            continue
        if pf is not None:
            x = lowpass_nan_aware(np.asarray(x, np.float64), pf)
        x0, x1 = x[j], x[j + 1]
        # y = x0 + w (x1 - x0): linear between the two rows, NaN if either is NaN
        y = x0 + w * (x1 - x0)
        y[on_lo] = x0[on_lo]
        y[on_hi] = x1[on_hi]
        out[name] = np.mod(y, 2.0 * np.pi) if name in WRAPPED else y
    return Rows(t_grid, out, rate_hz, fc_hz if pf is not None else None)


# --------------------------------------------------------------------------- MATLAB names


def _valid_matlab(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not s or s[0] not in string.ascii_letters:
        s = "x" + s
    if s in MATLAB_KEYWORDS:
        s = "x" + s[0].upper() + s[1:]
    return s


def _hashed_matlab(name: str, valid: str) -> str:
    digest = hashlib.sha1(name.encode()).hexdigest()[:8]
    return f"{valid[:MATLAB_NAME_MAX - 9]}_{digest}"


def matlab_names(names: Sequence[str], reserved: Sequence[str] = ()) -> dict[str, str]:
    """Map names to valid, unique MATLAB identifiers of at most 63 characters.

    1. Characters other than ``A-Z a-z 0-9 _`` become ``_``; a name that does not start
       with a letter gets an ``x`` in front; a MATLAB keyword ``kw`` becomes ``xKw``.
    2. A name that is then longer than 63 characters, or equal to a ``reserved`` name, or
       equal to another name's result (unless it was already valid and unchanged: that
       one keeps it) is shortened to its first 54 characters, ``_`` and the first 8 hex
       digits of the SHA-1 of the *original* name: at most 63 characters,
       deterministic and independent of the order of the names.

    Raises
    ------
    InputError
        If two results still coincide (a SHA-1 prefix collision).
    """
    valid = {n: _valid_matlab(n) for n in names}
    counts = Counter(valid.values())
    taken = set(reserved)
    out: dict[str, str] = {}
    for n in names:
        v = valid[n]
        clash = v in taken or (counts[v] > 1 and v != n)
        out[n] = _hashed_matlab(n, v) if clash or len(v) > MATLAB_NAME_MAX else v
    assert all(_MATLAB_NAME.match(v) for v in out.values()), out
    if len(set(out.values()) | taken) != len(out) + len(taken):
        dup = [v for v, c in Counter([*out.values(), *taken]).items() if c > 1]
        raise InputError(f"MATLAB names: {dup[0]!r} would name two variables")
    return out


def _is_number(v: Any) -> bool:
    return v is None or (isinstance(v, int | float) and not isinstance(v, bool))


def _int64(v: int) -> Any:
    return np.int64(v) if -(1 << 63) <= v < (1 << 63) else float(v)


def matlab_value(obj: Any, path: str = "", renamed: list[dict[str, str]] | None = None
                 ) -> Any:
    """A JSON value as what ``scipy.io.savemat`` writes as the MATLAB value users expect.

    It follows MATLAB's ``jsondecode``, except for ``null``, which becomes NaN, and
    integers, which stay exact (int64):

    * object -> struct, the keys mapped by :func:`matlab_names` (each renamed key is
      appended to ``renamed`` as ``{"name": "<path>.<key>", "matlab": "<field>"}``);
    * array of objects with the same keys -> struct array (n, 1);
    * array of numbers and nulls -> column (n, 1): int64 if all integers, else double;
    * array of booleans -> logical column (n, 1);
    * array of equally long arrays of numbers -> matrix (n, m);
    * empty array -> ``[]`` (0 x 0 double);
    * anything else (strings, mixtures) -> cell column (n, 1);
    * null -> NaN; true/false -> logical; integer -> int64; string -> char.
    """
    if renamed is None:
        renamed = []
    if obj is None:
        return np.nan
    if isinstance(obj, bool):
        return np.bool_(obj)
    if isinstance(obj, int):
        return _int64(obj)
    if isinstance(obj, float | str):
        return obj
    if isinstance(obj, Mapping):
        names = matlab_names([str(k) for k in obj])
        out = {}
        for k, v in obj.items():
            key = str(k)
            if names[key] != key:
                renamed.append({"name": f"{path}.{key}".lstrip("."), "matlab": names[key]})
            out[names[key]] = matlab_value(v, f"{path}.{key}", renamed)
        return out
    if isinstance(obj, list | tuple):
        return _matlab_list(list(obj), path, renamed)
    raise InputError(f"summary.json: {path.lstrip('.')}: cannot export {type(obj).__name__}")


def _numeric(values: list[Any]) -> Array:
    if all(isinstance(v, int) for v in values):
        return np.array([_int64(v) for v in values])
    return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)


def _matlab_list(items: list[Any], path: str, renamed: list[dict[str, str]]) -> Any:
    n = len(items)
    if n == 0:
        return np.zeros((0, 0))
    if all(isinstance(v, Mapping) for v in items) and \
            len({tuple(map(str, v)) for v in items}) == 1:
        keys = [str(k) for k in items[0]]
        names = matlab_names(keys)
        for k in keys:
            if names[k] != k:
                renamed.append({"name": f"{path}[].{k}".lstrip("."), "matlab": names[k]})
        arr = np.empty((n, 1), dtype=[(names[k], object) for k in keys])
        for i, v in enumerate(items):
            arr[i, 0] = tuple(matlab_value(x, f"{path}[{i}].{k}", renamed)
                              for k, x in zip(keys, v.values(), strict=True))
        return arr
    if all(_is_number(v) for v in items):
        return _numeric(items).reshape(n, 1)
    if all(isinstance(v, bool) for v in items):
        return np.array(items, dtype=bool).reshape(n, 1)
    if all(isinstance(v, list) and v and all(_is_number(x) for x in v) for v in items) and \
            len({len(v) for v in items}) == 1:
        return _numeric([x for v in items for x in v]).reshape(n, len(items[0]))
    cell = np.empty((n, 1), dtype=object)
    for i, v in enumerate(items):
        cell[i, 0] = matlab_value(v, f"{path}[{i}]", renamed)
    return cell


# --------------------------------------------------------------------------- writers


def _time_s(t_ns: NDArray[np.int64], t0_ns: int) -> Array:
    return (t_ns - t0_ns).astype(np.float64) * 1e-9


def _iso_utc(t_ns: NDArray[np.int64]) -> Array:
    """ISO 8601 UTC strings with ns, e.g. ``2026-03-02T10:00:00.000100006Z``."""
    return np.datetime_as_string(t_ns.astype("datetime64[ns]"), unit="ns", timezone="UTC")


def _write_csv(f: IO[bytes], rows: Rows, t0_ns: int) -> None:
    import pyarrow as pa
    import pyarrow.csv as pcsv

    names = [*TIME_COLUMNS, *map(csv_column_name, rows.columns)]
    f.write((",".join(map(_csv_field, names)) + "\n").encode())
    opts = pcsv.WriteOptions(include_header=False, null_string="NaN", quoting_style="none")
    with pcsv.CSVWriter(f, _csv_schema(rows), write_options=opts) as w:
        for a in range(0, rows.t_ns.size, _CSV_BATCH_ROWS):
            sl = slice(a, a + _CSV_BATCH_ROWS)
            t = rows.t_ns[sl]
            arrays = [pa.array(_iso_utc(t)), pa.array(_time_s(t, t0_ns)), pa.array(t)]
            for col in rows.columns.values():
                x = col[sl]
                if x.dtype.kind == "f":
                    # float32 is the only loss: the shortest text that round-trips it
                    arrays.append(pa.array(x.astype(np.float32), mask=np.isnan(x)))
                else:
                    arrays.append(pa.array(x))
            w.write_batch(pa.RecordBatch.from_arrays(arrays, names=names))


def _csv_field(text: str) -> str:
    """A header field, quoted (RFC 4180) only when it must be."""
    if any(c in text for c in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _csv_schema(rows: Rows) -> Any:
    import pyarrow as pa

    fields = [pa.field("time_utc", pa.string()), pa.field("time_s", pa.float64()),
              pa.field("t_ns", pa.int64())]
    for name, col in rows.columns.items():
        fields.append(pa.field(csv_column_name(name),
                               pa.float32() if col.dtype.kind == "f" else pa.int64()))
    return pa.schema(fields)


def _write_parquet(f: IO[bytes], rows: Rows, t0_ns: int, info: dict[str, Any],
                   summary: dict[str, Any]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {"t_ns": rows.t_ns, "time_s": _time_s(rows.t_ns, t0_ns), **rows.columns}
    fields = [pa.field(n, pa.from_numpy_dtype(a.dtype),
                       metadata={"unit": column_unit(n)}) for n, a in arrays.items()]
    schema = pa.schema(fields, metadata={EXPORT_METADATA: orjson.dumps(info),
                                         "rascal.summary": orjson.dumps(summary)})
    table = pa.Table.from_arrays([pa.array(a) for a in arrays.values()], schema=schema)
    pq.write_table(table, f, compression="lz4")


def _write_mat(f: IO[bytes], rows: Rows, t0_ns: int, info: dict[str, Any],
               summary: dict[str, Any]) -> None:
    from scipy.io import savemat

    names = matlab_names(list(rows.columns), reserved=MAT_RESERVED)
    renamed: list[dict[str, str]] = [{"name": n, "matlab": v} for n, v in names.items()
                                     if n != v]
    meta = matlab_value(summary, "", renamed)
    if MAT_EXPORT_KEY in meta:
        raise InputError(f"summary.json: key {MAT_EXPORT_KEY!r} clashes with the export's "
                         "own meta field")
    col_info = [{"name": n, "matlab": names[n], "unit": column_unit(n)} for n in rows.columns]
    export_meta = {**info, "columns": [{"name": "t", "matlab": "t", "unit": column_unit("t")},
                                       {"name": "t_ns", "matlab": "t_ns",
                                        "unit": column_unit("t_ns")}, *col_info]}
    meta[MAT_EXPORT_KEY] = matlab_value(export_meta)
    # the renamings are recorded verbatim (not run through matlab_value's own renaming)
    arr = np.empty((len(renamed), 1), dtype=[("name", object), ("matlab", object)])
    for i, r in enumerate(renamed):
        arr[i, 0] = (r["name"], r["matlab"])
    meta[MAT_EXPORT_KEY]["renamed"] = arr if renamed else np.zeros((0, 0))
    mdict: dict[str, Any] = {"t": _time_s(rows.t_ns, t0_ns).reshape(-1, 1),
                             "t_ns": rows.t_ns.reshape(-1, 1)}
    for n, col in rows.columns.items():
        mdict[names[n]] = _mat_column(col)
    mdict["meta"] = meta
    # units.<variable> = 'rad', ...: the one struct a plot label reads
    mdict["units"] = {c["matlab"]: c["unit"] for c in export_meta["columns"]}
    savemat(f, mdict, format="5", long_field_names=True, do_compression=False,
            oned_as="column")


def _mat_column(col: Array) -> Array:
    """A column as an (n, 1) MAT variable. Integers become double when it holds them
    exactly (``blades_used``): MATLAB's int64 arithmetic rounds a mixed expression such as
    ``0.5 * x`` to an integer. ``t_ns`` stays int64 (ns since the epoch need 61 bits)."""
    x = np.ascontiguousarray(col).reshape(-1, 1)
    if x.dtype.kind in "iu" and (x.size == 0 or int(np.max(np.abs(x))) <= _DOUBLE_EXACT):
        return x.astype(np.float64)
    return x


# --------------------------------------------------------------------------- MCAP


def _blade_groups(names: Sequence[str], source: str) -> dict[int, list[tuple[str, str]]]:
    """``{k: [(base, column), ...]}`` from ``base_k`` column names."""
    groups: dict[int, list[tuple[str, str]]] = {}
    for n in names:
        m = _BLADE_COLUMN.match(n)
        if m is None:
            raise InputError(f"{source}: column {n!r} has no blade number (expected name_k)")
        groups.setdefault(int(m["k"]), []).append((m["base"], n))
    return dict(sorted(groups.items()))


def _block_schema(title: str, description: str, fields: Mapping[str, tuple[str, bool]]
                  ) -> bytes:
    """JSON Schema (draft 2020-12) of a block: ``t0_ns``, ``dt_ns`` and value arrays;
    ``fields`` maps a name to (unit, is_integer)."""
    props: dict[str, Any] = {
        "t0_ns": {"type": "integer",
                  "description": "time of the block's first sample, ns since the Unix epoch"},
        "dt_ns": {"type": "array", "items": {"type": "integer", "minimum": 0},
                  "description": "each sample's offset from t0_ns, ns, increasing"},
    }
    for name, (unit, is_int) in fields.items():
        item = {"type": "integer"} if is_int else {"type": ["number", "null"]}
        props[name] = {"type": "array", "items": item,
                       "description": f"{name} samples, {unit}; null = not estimable"}
    return orjson.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema",
                         "title": title, "description": description, "type": "object",
                         "properties": props, "required": ["t0_ns", "dt_ns", *fields]})


def _scalar_schema(title: str, description: str, fields: Mapping[str, tuple[str, bool]]
                   ) -> bytes:
    props = {name: {"type": "integer" if is_int else ["number", "null"],
                    "description": f"{unit}; null = not estimable"}
             for name, (unit, is_int) in fields.items()}
    return orjson.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema",
                         "title": title, "description": description, "type": "object",
                         "properties": props, "required": list(fields)})


@dataclass(frozen=True)
class _Topic:
    """One MCAP topic: its columns, as (JSON field, column) pairs."""

    topic: str
    schema_name: str
    schema: bytes
    fields: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class McapTopics:
    """The topics of an MCAP export: the one list the writer registers and the layout
    reads (:meth:`channels`)."""

    blocks: tuple[_Topic, ...]
    plots: tuple[_Topic, ...]
    health: tuple[_Topic, ...]

    @property
    def all(self) -> tuple[_Topic, ...]:
        return (*self.blocks, *self.plots, *self.health)

    def channels(self) -> dict[str, list[str]]:
        """topic -> its message fields (the JSON keys of its schema)."""
        return {tp.topic: [name for name, _ in tp.fields] for tp in self.all}


def _mcap_topics(red: Reduction, health: Health | None = None) -> McapTopics:
    """The block topics (full rate, rad), the plot topics (decimated, deg) and the health
    topics (one message per change), under the names of ``products/foxglove.py``."""
    blocks: list[_Topic] = []
    plots: list[_Topic] = []
    for k, cols in _blade_groups(red.blade_columns, str(red.folder / "blades.parquet")).items():
        units = {b: (column_unit(c), red.columns[c].dtype.kind in "iu") for b, c in cols}
        blocks.append(_Topic(
            blade_block_topic(k), "rascal.reduced.BladeBlock",
            _block_schema("rascal.reduced.BladeBlock",
                          "rascal-reduce: one blade's reduced states over a 50-ms block "
                          "(blades.parquet, docs/outputs.md)", units), tuple(cols)))
        pcols = tuple((f"{b}_deg", c) for b, c in cols if b in PLOT_BLADE_COLUMNS)
        if pcols:
            plots.append(_Topic(
                blade_plot_topic(k), "rascal.plot.Blade",
                _scalar_schema("rascal.plot.Blade",
                               "rascal-reduce: one blade's angles, one sample per message, "
                               "decimated (anti-aliased)",
                               {f: ("deg", False) for f, _ in pcols}), pcols))
    tcols = tuple((c, c) for c in red.tpp_columns)
    blocks.append(_Topic(
        TPP_BLOCK_TOPIC, "rascal.reduced.TppBlock",
        _block_schema("rascal.reduced.TppBlock",
                      "rascal-reduce: the tip-path plane over a 50-ms block (tpp.parquet, "
                      "docs/outputs.md)",
                      {c: (column_unit(c), red.columns[c].dtype.kind in "iu")
                       for c in red.tpp_columns}), tcols))
    pt = tuple((f"{c}_deg", c) for c in red.tpp_columns
               if c.startswith(("beta", "zeta")) and "_dot" not in c)
    pt += tuple((c, c) for c in red.tpp_columns if c == "blades_used")
    if pt:
        plots.append(_Topic(
            TPP_PLOT_TOPIC, "rascal.plot.Tpp",
            _scalar_schema("rascal.plot.Tpp",
                           "rascal-reduce: tip-path-plane coefficients, one sample per "
                           "message, decimated (anti-aliased)",
                           {f: ("deg" if f.endswith("_deg") else column_unit(c),
                                red.columns[c].dtype.kind in "iu") for f, c in pt}), pt))
    return McapTopics(tuple(blocks), tuple(plots),
                      () if health is None else tuple(_health_topics(health)))


# --------------------------------------------------------------------------- health


#: the states of health.parquet's ``laser_k`` and ``accel_k`` (docs/outputs.md), in the
#: order of their codes in the MCAP health topics (docs/export.md): 0, 1, 2
HEALTH_STATES = ("ok", "degraded", "failed")
#: the same for ``theta_source_k``: 0 to 4
THETA_SOURCES = ("laser", "extrapolated", "rebuilt", "extrapolated_far", "none")
#: health.parquet's columns: ``<system>_<k>``
_HEALTH_COLUMN = re.compile(r"^(?P<system>laser|accel|theta_source)_(?P<k>\d+)$")


@dataclass(frozen=True)
class Health:
    """``health.parquet`` on the reduction's rows (``docs/outputs.md``).

    Attributes
    ----------
    codes : dict of str to ndarray of int8, shape (n,)
        Per column (``laser_k``, ``accel_k``, ``theta_source_k``), each row's state as its
        index in ``states[column]``.
    states : dict of str to tuple of str
        The states of a column, in code order: ``ok``, ``degraded``, ``failed`` (lasers,
        accelerometers); ``laser``, ``extrapolated``, ``rebuilt``, ``extrapolated_far``,
        ``none`` (the source of θ).
    """

    codes: dict[str, NDArray[np.int8]]
    states: dict[str, tuple[str, ...]]


def read_health(red: Reduction) -> Health | None:
    """``DIR/health.parquet``, checked against the reduction's rows; ``None`` (with a
    warning) when the folder has none.

    Raises
    ------
    InputError
        An unreadable file, other rows than ``blades.parquet``, an unknown column or state.
    """
    import pyarrow.compute as pc

    path = red.folder / "health.parquet"
    if not path.is_file():
        log.warning("%s: no health.parquet; the MCAP export has no health topics", red.folder)
        return None
    table = _read_table(path)
    if "t_ns" not in table.column_names or \
            not np.array_equal(table.column("t_ns").to_numpy(), red.t_ns):
        raise InputError(f"{path}: t_ns differs from blades.parquet")
    codes: dict[str, NDArray[np.int8]] = {}
    states: dict[str, tuple[str, ...]] = {}
    for name in (c for c in table.column_names if c != "t_ns"):
        m = _HEALTH_COLUMN.match(name)
        if m is None:
            raise InputError(f"{path}: column {name!r} is not laser_k, accel_k or "
                             "theta_source_k")
        known = THETA_SOURCES if m["system"] == "theta_source" else HEALTH_STATES
        col = pc.dictionary_encode(table.column(name)).combine_chunks()
        if col.null_count:
            raise InputError(f"{path}: column {name!r} has {col.null_count} nulls")
        values = col.dictionary.to_pylist()
        bad = [v for v in values if v not in known]
        if bad:
            raise InputError(f"{path}: column {name!r} holds {bad[0]!r}, expected one of "
                             f"{', '.join(known)}")
        lut = np.array([known.index(v) for v in values], dtype=np.int8)
        codes[name] = lut[col.indices.to_numpy(zero_copy_only=False)]
        states[name] = tuple(known)
    return Health(codes, states)


def _health_topics(health: Health) -> list[_Topic]:
    """One topic per blade: each system's state (a string) and its code (an integer)."""
    topics = []
    for k, cols in _blade_groups(list(health.codes), "health.parquet").items():
        props: dict[str, Any] = {}
        fields: list[tuple[str, str]] = []
        for system, col in cols:
            st = health.states[col]
            codes = ", ".join(f"{i} = {v}" for i, v in enumerate(st))
            props[system] = {"type": "string", "enum": list(st),
                             "description": f"{system} state of blade {k} (health.parquet)"}
            props[f"{system}_code"] = {"type": "integer", "minimum": 0,
                                       "maximum": len(st) - 1,
                                       "description": f"the {system} state as a number: "
                                                      f"{codes}"}
            fields += [(system, col), (f"{system}_code", col)]
        schema = orjson.dumps({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "rascal.health.Blade",
            "description": "rascal-reduce: one blade's health (health.parquet); a message at "
                           "the window's first and last rows and on both sides of each change "
                           "of state", "type": "object", "properties": props,
            "required": list(props)})
        topics.append(_Topic(health_topic(k), "rascal.health.Blade", schema, tuple(fields)))
    return topics


def _health_change_rows(codes: Sequence[NDArray[np.int8]]) -> NDArray[np.intp]:
    """The rows that carry every change of the ``codes`` columns (each of shape (n,)):
    the first and the last row, and both rows on the two sides of each change, so that
    a step plot and a state-transition plot of these rows alone are exact."""
    n = codes[0].size
    change = np.zeros(max(n - 1, 0), dtype=bool)
    for c in codes:
        change |= c[1:] != c[:-1]
    i = np.flatnonzero(change)
    return np.unique(np.concatenate([[0, n - 1], i, i + 1]))


def _health_messages(health: Health, topics: Sequence[_Topic], rows: slice,
                     t_ns: NDArray[np.int64]) -> dict[str, tuple[NDArray[np.int64], list[bytes]]]:
    """Per health topic: the message times and JSON bodies over the window ``rows``."""
    out = {}
    for tp in topics:
        cols = {col: health.codes[col][rows] for _, col in tp.fields}
        at = _health_change_rows(list(cols.values()))
        bodies = []
        for i in at.tolist():
            doc: dict[str, Any] = {}
            for name, col in tp.fields:
                code = int(cols[col][i])
                doc[name] = code if name.endswith("_code") else health.states[col][code]
            bodies.append(orjson.dumps(doc))
        out[tp.topic] = (t_ns[rows][at], bodies)
    return out


def _metadata_map(doc: Mapping[str, Any]) -> dict[str, str]:
    """string -> string: strings as they are, everything else JSON-encoded."""
    return {str(k): v if isinstance(v, str) else orjson.dumps(v).decode()
            for k, v in doc.items()}


def _write_mcap(f: IO[bytes], red: Reduction, topics: McapTopics, full: Rows, plot: Rows,
                health: dict[str, tuple[NDArray[np.int64], list[bytes]]], info: dict[str, Any]
                ) -> None:
    from mcap.writer import CompressionType, Writer

    block_topics, plot_topics = topics.blocks, topics.plots
    w = Writer(f, chunk_size=MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD)
    w.start(profile="", library=f"rascal-reduce {__version__}")
    channels: dict[str, int] = {}
    for tp in topics.all:
        sid = w.register_schema(tp.schema_name, "jsonschema", tp.schema)
        channels[tp.topic] = w.register_channel(tp.topic, "json", sid)
    w.add_metadata(MCAP_SUMMARY_METADATA, _metadata_map(red.summary))
    w.add_metadata(EXPORT_METADATA, _metadata_map(info))
    inp = red.summary.get("input")
    flight_md = inp.get("metadata") if isinstance(inp, dict) else None
    if isinstance(flight_md, dict) and flight_md and \
            all(isinstance(v, str) for v in flight_md.values()):
        w.add_metadata(MCAP_FLIGHT_METADATA, {str(k): v for k, v in flight_md.items()})
    seq = dict.fromkeys(channels.values(), 0)

    t = full.t_ns
    blk = t // MCAP_BLOCK_NS
    bounds = np.flatnonzero(np.concatenate([[True], blk[1:] != blk[:-1], [True]]))
    n_blocks = bounds.size - 1
    plot_deg = {tp.topic: [np.degrees(plot.columns[c]) if plot.columns[c].dtype.kind == "f"
                           else plot.columns[c] for _, c in tp.fields] for tp in plot_topics}
    for s in range(0, n_blocks, _MCAP_SEGMENT_BLOCKS):
        e = min(s + _MCAP_SEGMENT_BLOCKS, n_blocks)
        a, b = int(bounds[s]), int(bounds[e])
        msgs: list[tuple[int, int, bytes]] = []
        seg_t = t[a:b]
        # per block of the segment: (row range in the segment, t0_ns, dt_ns)
        seg_blocks = []
        for bi in range(s, e):
            lo, hi = int(bounds[bi]) - a, int(bounds[bi + 1]) - a
            t0 = int(seg_t[lo])
            seg_blocks.append((lo, hi, t0, (seg_t[lo:hi] - t0).tolist()))
        for tp in block_topics:
            ch = channels[tp.topic]
            lists = [(name, full.columns[c][a:b].tolist()) for name, c in tp.fields]
            for lo, hi, t0, dt in seg_blocks:
                doc: dict[str, Any] = {"t0_ns": t0, "dt_ns": dt}
                for name, vals in lists:
                    doc[name] = vals[lo:hi]
                msgs.append((t0, ch, orjson.dumps(doc)))
        # the plot samples in [this segment's first row, the next segment's first row),
        # the first segment taking those before its first row, too
        pa_ = 0 if s == 0 else int(np.searchsorted(plot.t_ns, t[a]))
        pb_ = plot.t_ns.size if e == n_blocks else int(np.searchsorted(plot.t_ns, t[b]))
        pt = plot.t_ns[pa_:pb_].tolist()
        for tp in plot_topics:
            ch = channels[tp.topic]
            keys = [name for name, _ in tp.fields]
            cols = [x[pa_:pb_].tolist() for x in plot_deg[tp.topic]]
            for ti, *vals in zip(pt, *cols, strict=True):
                msgs.append((ti, ch, orjson.dumps(dict(zip(keys, vals, strict=True)))))
        # the health changes in the same span
        for topic, (ht, bodies) in health.items():
            ha = 0 if s == 0 else int(np.searchsorted(ht, t[a]))
            hb = ht.size if e == n_blocks else int(np.searchsorted(ht, t[b]))
            msgs += zip(ht[ha:hb].tolist(), [channels[topic]] * (hb - ha), bodies[ha:hb],
                        strict=True)
        msgs.sort(key=itemgetter(0, 1))
        for ti, ch, data in msgs:
            w.add_message(ch, log_time=ti, data=data, publish_time=ti, sequence=seq[ch])
            seq[ch] += 1
    w.finish()


# --------------------------------------------------------------------------- the call


def default_output(reduced_dir: str | Path, fmt: str) -> Path:
    """``DIR/export/<DIR name>.<ext>``."""
    d = Path(reduced_dir)
    return d / "export" / f"{d.resolve().name or 'reduction'}.{FORMATS[fmt]}"


def layout_output(mcap_path: str | Path) -> Path:
    """The Foxglove layout beside an MCAP export: ``<name>.layout.json`` for
    ``<name>.mcap`` (any other name: ``<name>.layout.json`` after the whole name)."""
    p = Path(mcap_path)
    return p.with_name(p.name.removesuffix(".mcap") + LAYOUT_SUFFIX)


def figure_blade(summary: Mapping[str, Any], blades: Sequence[int]) -> int:
    """The blade of the layout's figure-4 panel: ``summary.json``'s ``options.figure_blade``
    (``run --blade``), else the first blade, with a warning."""
    opts = summary.get("options")
    k = opts.get("figure_blade") if isinstance(opts, dict) else None
    if isinstance(k, int) and not isinstance(k, bool) and k in blades:
        return k
    first = min(blades) if blades else 1
    if k is None:
        log.warning("summary.json records no figure blade (options.figure_blade); the "
                    "layout's figure-4 panel shows blade %d", first)
    else:
        log.warning("summary.json's figure blade %r is not a blade of the export; the "
                    "layout's figure-4 panel shows blade %d", k, first)
    return first


def _mcap_layout(red: Reduction, topics: McapTopics) -> tuple[bytes, int]:
    """The layout JSON (``products/foxglove.py``) of these topics, and its figure blade."""
    from rascal_reduce.products.foxglove import foxglove_layout

    blades = sorted(_blade_groups(red.blade_columns, str(red.folder / "blades.parquet")))
    k = figure_blade(red.summary, blades)
    estimate = {"causal": "causal filter", "realtime": "real-time filter"}.get(
        str(red.summary.get("mode")), "smoother")
    layout = foxglove_layout(topics.channels(), blades, k, estimate)
    return orjson.dumps(layout, option=orjson.OPT_INDENT_2) + b"\n", k


def _export_mcap(red: Reduction, full: Rows, rows: slice, window: tuple[int, int],
                 rate_hz: float | None, info: dict[str, Any], path: Path, overwrite: bool
                 ) -> Rows:
    """The MCAP and, beside it, its Foxglove layout: each written atomically, the layout
    committed after the MCAP; returns the plot rows."""
    health = read_health(red)
    topics = _mcap_topics(red, health)
    plot_cols = {c: red.columns[c] for tp in topics.plots for _, c in tp.fields}
    plot = resample(red.t_ns, plot_cols, rate_hz or MCAP_PLOT_RATE_HZ, red.t0_ns, *window)
    changes = {} if health is None else _health_messages(health, topics.health, rows, red.t_ns)
    layout, k = _mcap_layout(red, topics)
    lpath = layout_output(path)
    info.update(rate_hz=plot.rate_hz, rows=int(full.t_ns.size), plot_rows=int(plot.t_ns.size),
                block_ns=MCAP_BLOCK_NS, layout=lpath.name, figure_blade=k,
                antialias=_antialias(plot))
    make_parent(path)
    with atomic_file(lpath, overwrite=overwrite) as lf:  # committed second
        lf.write(layout)
        with atomic_file(path, overwrite=overwrite) as f:
            _write_mcap(f, red, topics, full, plot, changes, info)
    log.info("wrote the Foxglove layout %s", lpath)
    return plot


def _antialias(rows: Rows) -> dict[str, Any] | None:
    if rows.cutoff_hz is None:
        return None
    return {"cutoff_hz": rows.cutoff_hz, "order": AA_ORDER, "zero_phase": True,
            "rule": "docs/export.md"}


def export_reduction(reduced_dir: Path, fmt: str, *, start_s: float | None = None,
                     end_s: float | None = None, rate_hz: float | None = None,
                     out: Path | None = None, overwrite: bool = False) -> Path:
    """Export a reduced folder to one file (``docs/export.md``) and return its path.

    ``mcap`` also writes its Foxglove layout beside it (:func:`layout_output`).

    Parameters
    ----------
    reduced_dir : Path
        The folder ``rascal-reduce run`` wrote.
    fmt : {"csv", "mat", "mcap", "parquet"}
    start_s, end_s : float, optional
        The window, s from the reduction's first row, both ends included.
    rate_hz : float, optional
        csv, mat, parquet: resample to this rate, anti-aliased (:func:`resample`); the
        reduction's own rows without it. mcap: the rate of the plot topics (default
        ``MCAP_PLOT_RATE_HZ``); the block topics stay at the full rate.
    out : Path, optional
        The file to write (default :func:`default_output`).
    overwrite : bool
        Replace an existing file (for mcap: the MCAP and its layout).

    Raises
    ------
    InputError
        An unknown format, a folder that is not a reduction, a bad window or rate.
    OutputExistsError
        ``out`` (or, for mcap, its layout) exists and ``overwrite`` is false.
    """
    t_start = time.perf_counter()
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    reduced_dir = Path(reduced_dir)
    path = Path(out) if out is not None else default_output(reduced_dir, fmt)
    for p in (path, layout_output(path)) if fmt == "mcap" else (path,):
        if p.is_dir():
            raise InputError(f"{p}: is a directory, expected an output file")
        if os.path.lexists(p) and not overwrite:
            raise OutputExistsError(f"{p}: exists (use --overwrite to replace it)")
    red = read_reduction(reduced_dir)
    lo_ns, hi_ns = window_ns(red.t_ns, start_s, end_s)
    rows = window_rows(red.t_ns, lo_ns, hi_ns)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"--rate {rate_hz}: expected a positive number of Hz")
    full = Rows(red.t_ns[rows], {n: c[rows] for n, c in red.columns.items()})
    if rate_hz is not None and fmt != "mcap":
        written = resample(red.t_ns, red.columns, rate_hz, red.t0_ns, lo_ns, hi_ns)
    else:
        written = full
    info = {
        "source": str(reduced_dir),
        "format": fmt,
        "software_version": __version__,
        "start_s": start_s,
        "end_s": end_s,
        "window_ns": [lo_ns, hi_ns],
        "first_row_ns": int(full.t_ns[0]),
        "last_row_ns": int(full.t_ns[-1]),
        "reduction_start_ns": red.t0_ns,
        "rate_hz": written.rate_hz,
        "antialias": _antialias(written),
        "rows": int(written.t_ns.size),
    }
    if fmt == "mcap":
        plot = _export_mcap(red, full, rows, (lo_ns, hi_ns), rate_hz, info, path, overwrite)
        what = f"{full.t_ns.size} rows, plot topics at {plot.rate_hz:g} Hz"
    else:
        make_parent(path)
        with atomic_file(path, overwrite=overwrite) as f:  # core/files.py: temp, rename
            if fmt == "csv":
                _write_csv(f, written, red.t0_ns)
            elif fmt == "parquet":
                _write_parquet(f, written, red.t0_ns, info, red.summary)
            else:
                _write_mat(f, written, red.t0_ns, info, red.summary)
        what = (f"{written.t_ns.size} rows" if written.rate_hz is None
                else f"{written.t_ns.size} rows at {written.rate_hz:g} Hz")
    log.info("exported %s (%s) to %s in %.2f s", reduced_dir, what, path,
             time.perf_counter() - t_start)
    return path
