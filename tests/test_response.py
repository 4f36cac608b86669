"""The frequency-response figure's transfer (issue 27; docs/report.md "Frequency
response"): a known gain and delay recovered from noisy records (the report's own
figure: tests/test_report.py)."""

from __future__ import annotations

import numpy as np
from scipy import signal

from rascal_reduce.plots.response import response

FS, REV_HZ = 1000.0, 27.0 / (2 * np.pi)


def _records(seed: int, n: int = 60_000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    b, a = signal.butter(4, 6 * REV_HZ / (FS / 2))
    return signal.lfilter(b, a, rng.normal(size=n))


def test_a_gain_and_a_delay_are_recovered():
    """Estimates ``0.9 × ref(t − 3 ms)`` plus independent noise (20 % of the signal's
    RMS) on four blades: H₁'s gain within 1.2 % of 0.9 and its phase within 0.3° of
    −360° f · 3 ms at 1 and 3/rev (measured 0.85 %, 0.22°, at 3/rev); the delay at
    1/rev 3.00 ± 0.06 ms (measured 3.04). An exact copy: gain 1 and phase 0 to 1e-9."""
    rng = np.random.default_rng(5)
    ref = {k: _records(k) for k in range(1, 5)}
    est = {}
    for k, r in ref.items():
        e = 0.9 * np.r_[np.zeros(3), r[:-3]]
        est[k] = e + rng.normal(0, 0.2 * r.std(), r.size)
    got = response(ref, est, FS, REV_HZ)
    assert got is not None
    for h in (1.0, 3.0):
        H = got.at(h)
        f = got.per_rev[np.argmin(np.abs(got.per_rev - h))] * REV_HZ
        assert abs(abs(H) - 0.9) <= 0.012 * 0.9
        assert abs(np.degrees(np.angle(H)) + 360 * f * 3e-3) <= 0.3
    assert abs(got.delay_ms(1.0, REV_HZ) - 3.0) <= 0.06
    same = response(ref, ref, FS, REV_HZ)
    assert same is not None
    assert np.abs(same.H - 1).max() <= 1e-9


def test_a_gap_is_bridged_and_a_short_record_is_none():
    """A 0.5-s NaN gap in one blade's estimate moves the 1/rev gain by under 0.5 %; a
    record shorter than two Welch segments gives no response."""
    ref = {1: _records(1)}
    est = {1: ref[1].copy()}
    est[1][20_000:20_500] = np.nan
    got = response(ref, est, FS, REV_HZ)
    assert got is not None and abs(abs(got.at(1.0)) - 1) <= 0.005
    assert response({1: ref[1][:3000]}, {1: ref[1][:3000]}, FS, REV_HZ) is None

