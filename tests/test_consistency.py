"""The windowed chi-square test of the two systems and its attribution (estimation.md §10),
on synthetic residuals with a known truth."""

import numpy as np
import pytest
from scipy import signal

from rascal_reduce.estimation import consistency as cons

FS = 100.0
CHANNELS = ("f1", "f2", "l1", "l2")


def _residuals(seed: int, seconds: float = 120.0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Correlated unit-σ noise per channel, as the ~10 Hz prefiltered evidence is."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    t_ns = (np.arange(n) * 1e9 / FS).astype(np.int64)
    sos = signal.butter(4, 10.0, fs=FS, output="sos")
    out = {}
    for c in CHANNELS:
        x = signal.sosfiltfilt(sos, rng.normal(size=n))
        out[c] = x / np.std(x)
    return t_ns, out


def _tests(t_ns, r):
    starts = cons.window_starts(int(t_ns[0]), int(t_ns[-1]))
    return {c: cons.windowed_test(t_ns, r[c], 1.0, starts, cons.WINDOW_S * FS) for c in r}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_healthy_residuals_raise_nothing(seed):
    t_ns, r = _residuals(seed)
    tests = _tests(t_ns, r)
    assert cons.attribute(1, tests) == []
    for w in tests.values():  # the measured degrees of freedom: correlated, not n
        assert 2.0 < w.nu_eff < 30.0
        assert w.centre == pytest.approx(1.0, rel=0.3)


def test_one_sensor_blames_that_accelerometer():
    t_ns, r = _residuals(4)
    span = (t_ns >= 40e9) & (t_ns < 43e9)
    r["f2"][span] += 6.0  # a loosened sensor: its own reading moves
    found = cons.attribute(2, _tests(t_ns, r))
    assert [(f.sensor, f.channel, f.kind) for f in found] == [("accel", "f2", "inconsistent")]
    f = found[0]
    assert f.start_ns <= 40e9 and f.end_ns >= 43e9 - 1e7
    assert f.end_ns - f.start_ns < 4.5e9


def test_several_sensors_blame_the_lasers():
    t_ns, r = _residuals(5)
    span = (t_ns >= 70e9) & (t_ns < 74e9)
    for c, g in (("f1", 8.0), ("f2", 5.0), ("l1", 3.0), ("l2", 0.5)):  # one motion, unevenly
        r[c][span] += g
    found = cons.attribute(3, _tests(t_ns, r))
    assert [(f.sensor, f.channel) for f in found] == [("laser", "*")]
    assert found[0].start_ns <= 70e9 and found[0].end_ns >= 74e9 - 1e7


def test_a_run_extends_through_untested_windows():
    t_ns, r = _residuals(6)
    span = (t_ns >= 50e9) & (t_ns < 53e9)
    r["l2"][span] += 6.0
    r["l2"][(t_ns >= 52e9) & (t_ns < 54e9)] = np.nan  # its end blanked by another detector
    found = cons.attribute(1, _tests(t_ns, r))
    assert [(f.sensor, f.channel) for f in found] == [("accel", "l2")]
    assert found[0].end_ns >= 54e9 - 1e7


def test_in_intervals_is_inclusive():
    t = np.arange(10, dtype=np.int64)
    m = cons.in_intervals(t, [(2, 4), (8, 8)])
    assert np.flatnonzero(m).tolist() == [2, 3, 4, 8]
