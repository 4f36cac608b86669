"""The report's plot functions (``rascal_reduce.plots``), on small seeded synthetic inputs.

Every plot must write a real 150-dpi PNG of about its figure size, with many colours; where
a plot encodes something checkable in its pixels (a fault shaded in its colour, a health
status in its colour) the test looks for it, and the absence of it without the input.
The numerical helpers are checked against closed forms: Parseval's theorem and the
frequency of a sinusoid (``spectra.psd``), the χ²₂ quantile ``−2 ln(1 − p)``
(``consistency.chi2_band``), and min/max/mean by brute force (``style.envelope``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rascal_reduce.physics.calibration import HangarData, fit_calibration
from rascal_reduce.plots import style
from rascal_reduce.plots.calibration import plot_blade_surfaces, plot_surface
from rascal_reduce.plots.consistency import ChiSquareStats, chi2_band, plot_consistency
from rascal_reduce.plots.evidence import Evidence, ScaleFit, plot_scale_evidence
from rascal_reduce.plots.figure4 import Figure4, plot_figure4
from rascal_reduce.plots.health import HEALTH_COLORS, plot_health, status_runs
from rascal_reduce.plots.histories import plot_blade_histories
from rascal_reduce.plots.spectra import plot_spectra, plot_spectrogram, psd, segment_length
from rascal_reduce.plots.style import FAULT_COLORS, FaultSpan, envelope, merge_spans
from rascal_reduce.plots.tpp import plot_tpp

OMEGA = 27.0
FS = 1000.0
N_BLADES = 4
CHANNELS = ("f1", "f2", "l1", "l2")


# --------------------------------------------------------------------------- helpers


def _png(path: Path, figsize_in: tuple[float, float], min_colours: int = 30) -> np.ndarray:
    """Check ``path`` is a non-trivial 150-dpi PNG of about ``figsize_in`` and return its
    RGB pixels."""
    assert path.is_file() and path.stat().st_size > 5_000, path
    with Image.open(path) as im:
        assert im.format == "PNG"
        dpi = im.info.get("dpi")
        assert dpi is not None and abs(dpi[0] - 150) < 0.5 and abs(dpi[1] - 150) < 0.5
        w, h = im.size
        rgb = np.asarray(im.convert("RGB"))
    # bbox_inches="tight" trims margins or adds room for outside legends: within ±30 %
    ew, eh = figsize_in[0] * 150, figsize_in[1] * 150
    assert 0.7 * ew <= w <= 1.3 * ew, (w, ew)
    assert 0.7 * eh <= h <= 1.3 * eh, (h, eh)
    packed = (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) \
        | rgb[..., 2]
    colours = np.unique(packed[::2, ::2])
    assert colours.size >= min_colours, colours.size
    non_white = np.mean(np.any(rgb < 245, axis=-1))
    assert 0.02 < non_white < 0.98, non_white
    return rgb


def _blend(hex_colour: str, alpha: float) -> np.ndarray:
    """``hex_colour`` at ``alpha`` over white, as matplotlib's Agg draws a translucent span."""
    c = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)
    return alpha * c + (1 - alpha) * 255.0


def _has_colour(rgb: np.ndarray, target: np.ndarray, tol: float = 6.0, min_px: int = 200
                ) -> bool:
    d = np.abs(rgb.astype(np.int16) - np.round(target).astype(np.int16)).max(axis=-1)
    return int((d <= tol).sum()) >= min_px


def _time(seconds: float, fs: float = FS) -> np.ndarray:
    return np.arange(int(seconds * fs)) / fs


def _blade_angles(rng: np.random.Generator, t: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
    """Per-rev flap, lag and feathering of four blades, with noise (rad)."""
    out = {}
    for k in range(1, N_BLADES + 1):
        psi = OMEGA * t + (k - 1) * np.pi / 2
        out[k] = {
            "beta": np.radians(3 + 2 * np.cos(psi - 0.3) + 0.3 * np.cos(2 * psi))
            + rng.normal(0, 1e-4, t.size),
            "zeta": np.radians(1 + 0.3 * np.sin(psi) + 0.05 * np.cos(4 * psi))
            + rng.normal(0, 1e-4, t.size),
            "theta": np.radians(10 + 4 * np.sin(psi + 0.2)) + rng.normal(0, 1e-4, t.size),
        }
    return out


# --------------------------------------------------------------------------- numerics


def test_psd_obeys_parseval_and_finds_the_sinusoid() -> None:
    rng = np.random.default_rng(1)
    t = _time(40.0)
    f0, a = 3 * OMEGA / (2 * np.pi), 0.7  # a 3/rev sinusoid
    sigma = 0.05
    x = a * np.sin(2 * np.pi * f0 * t) + rng.normal(0, sigma, t.size)
    L = segment_length(x.size, FS, OMEGA)
    f, p, n = psd(x, FS, L)
    assert n == (x.size - L) // (L // 2) + 1  # 50 % overlap
    df = f[1] - f[0]
    # Parseval: the PSD integrates to the variance, a²/2 + σ²
    assert np.sum(p) * df == pytest.approx(a**2 / 2 + sigma**2, rel=0.03)
    assert abs(f[np.argmax(p)] - f0) <= df
    # white noise alone: a flat level 2σ²/fs (one-sided)
    _, pn, _ = psd(rng.normal(0, sigma, t.size), FS, L)
    assert np.median(pn[5:-5]) == pytest.approx(2 * sigma**2 / FS, rel=0.1)


def test_psd_skips_segments_with_nan() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=8192)
    y = x.copy()
    y[100] = np.nan  # spoils the first segment (0..1023) only
    _, p_all, n_all = psd(x, FS, 1024)
    _, p_gap, n_gap = psd(y, FS, 1024)
    assert n_gap == n_all - 1 and np.isfinite(p_gap).all()
    f, p, n = psd(np.full(4096, np.nan), FS, 1024)
    assert n == 0 and np.isnan(p).all()



def test_psd_is_the_noise_floors_welch() -> None:
    """The report's spectra and the noise floors are one estimator (noise.welch_psd,
    scipy's welch with the periodic Hann window): the same PSD of the same record."""
    from rascal_reduce.estimation.noise import welch_psd

    x = np.random.default_rng(3).normal(size=10000)
    f, p, _ = psd(x, FS, 1024)
    fw, pw = welch_psd(x, FS, 1024)
    np.testing.assert_array_equal(f, fw)
    np.testing.assert_allclose(p, pw, rtol=1e-12)

def test_chi2_band_matches_the_closed_form_for_two_degrees_of_freedom() -> None:
    # χ²₂ has the quantile −2 ln(1 − p); the band is centre · quantile / ν
    s = ChiSquareStats(centre=0.9, nu_eff=2.0, threshold=9.0)
    lo, hi = chi2_band(s, prob=0.99)
    assert lo == pytest.approx(0.9 * -2 * np.log(1 - 0.005) / 2, rel=1e-9)
    assert hi == pytest.approx(0.9 * -2 * np.log(1 - 0.995) / 2, rel=1e-9)
    assert np.isnan(chi2_band(ChiSquareStats(np.nan, 3.0, 1.0))[0])


def test_envelope_keeps_peaks_and_gaps() -> None:
    rng = np.random.default_rng(3)
    y = rng.normal(size=100_000)
    y[50_000:50_200] = np.nan
    t = np.arange(y.size, dtype=float)
    env = envelope(t, y, bins=1000)
    assert env is not None
    _, lo, hi, mean = env
    for i in (0, 123, 999):
        seg = y[i * 100:(i + 1) * 100]
        assert lo[i] == np.min(seg) and hi[i] == np.max(seg)
        assert mean[i] == pytest.approx(np.mean(seg))
    assert np.isnan(lo[500]) and np.isnan(hi[501]) and np.isnan(mean[500])
    assert np.nanmax(hi) == np.nanmax(y) and np.nanmin(lo) == np.nanmin(y)
    assert envelope(t[:1000], y[:1000], bins=1000) is None  # short: drawn as is


def test_span_helpers() -> None:
    assert merge_spans([(5, 6), (0, 2), (1, 3), (3, 4)]) == [(0, 4), (5, 6)]
    assert status_runs(np.array([0, 0, 2, 2, 2, 1, 0])) == [(0, 1, 0), (2, 4, 2), (5, 5, 1),
                                                            (6, 6, 0)]
    mask = style.in_spans(np.arange(10.0), [(2, 3), (7, 7)])
    assert list(np.flatnonzero(mask)) == [2, 3, 7]


# --------------------------------------------------------------------------- plots


def test_figure4_with_its_delay_zoom(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    t = _time(20.0)
    t_ns = (1_772_445_600_000_000_000 + t * 1e9).astype(np.int64)
    laser = np.radians(3 + 2 * np.cos(OMEGA * t))
    delay_s = 0.052
    causal = np.radians(3 + 2 * np.cos(OMEGA * (t - delay_s)))
    smooth = laser + rng.normal(0, 1e-5, t.size)
    fig4 = Figure4(1, t_ns, laser, causal, smooth, delay_s * 1e3, OMEGA)
    _png(plot_figure4(fig4, tmp_path / "f4.png"), (9, 10.5))
    _png(plot_figure4(fig4, tmp_path / "f4b.png", t0_ns=int(t_ns[0]) - 10**9), (9, 10.5))
    nan = Figure4(1, t_ns, laser, np.full(t.size, np.nan), smooth, float("nan"), OMEGA)
    p = plot_figure4(nan, tmp_path / "f4n.png")
    assert p.is_file()


def test_figure4_on_a_short_stretch_between_lost_lasers(tmp_path: Path) -> None:
    """Lasers lost for most of the figure's rows, then found again for less than a
    revolution at the end (a simulated faults flight, seed 3): the plot shows the longest
    stretch the three share and does not fail on a window shorter than its search."""
    t = _time(2.0)
    t_ns = (1_772_445_600_000_000_000 + t * 1e9).astype(np.int64)
    laser = np.radians(3 + 2 * np.cos(OMEGA * t))
    laser[:40] = np.nan
    laser[60: t.size - 30] = np.nan
    causal = np.radians(3 + 2 * np.cos(OMEGA * (t - 0.05)))
    fig4 = Figure4(1, t_ns, laser, causal, laser.copy(), float("nan"), OMEGA)
    _png(plot_figure4(fig4, tmp_path / "f4s.png"), (9, 10.5))
    ok = np.zeros(t.size, bool)
    ok[[3, 4, 10, 11, 12]] = True
    from rascal_reduce.plots.figure4 import _longest_run
    assert _longest_run(ok).tolist() == [10, 11, 12]
    assert _longest_run(np.zeros(5, bool)).size == 0


@pytest.mark.parametrize("n", [500, 40_000])
def test_sigma_band_spans_the_widest_edges(n: int) -> None:
    """style.draw_band: drawn as it is when short; per screen column when long, from the
    lowest lower edge to the highest upper one, so a widening σ is never lost."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rascal_reduce.plots.style import draw_band

    rng = np.random.default_rng(11)
    t = np.linspace(0, 10, n)
    y = np.sin(t) + rng.normal(0, 0.01, n)
    s = np.full(n, 0.01)
    s[n // 2: n // 2 + 30] = 0.5  # a blade's lasers lost for 30 samples
    fig, ax = plt.subplots()
    draw_band(ax, t, y - 2 * s, y + 2 * s, "k")
    (band,) = ax.collections
    ymin, ymax = band.get_datalim(ax.transData).intervaly
    assert ymin == pytest.approx(np.min(y - 2 * s)) and ymax == pytest.approx(np.max(y + 2 * s))
    plt.close(fig)


@pytest.mark.slow
def test_blade_histories_shade_the_faults(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    t = _time(30.0, fs=400.0)
    blades = _blade_angles(rng, t)
    blades[3]["beta"][5000:9000] = np.nan  # a gap stays a gap
    faults = [FaultSpan(3, "laser", "d1", "stuck", 10.0, 15.0),
              FaultSpan(3, "laser", "d2", "stuck", 10.0, 15.0),  # overlaps: merged
              FaultSpan(2, "accel", "f2", "dropout", 20.0, 22.0),
              FaultSpan(1, "laser", "d2", "invalid", 25.0, 25.0)]  # an instant still shows
    rgb = _png(plot_blade_histories(t, blades, faults, tmp_path / "h.png"), (14, 8.4))
    laser = _blend(FAULT_COLORS["laser"], 0.25)
    accel = _blend(FAULT_COLORS["accel"], 0.25)
    # a shaded interval is thousands of pixels of its blend; text antialiasing is not
    assert _has_colour(rgb, laser, tol=3, min_px=3000)
    assert _has_colour(rgb, accel, tol=3, min_px=3000)
    rgb0 = _png(plot_blade_histories(t, blades, [f for f in faults if f.blade > 4],
                                     tmp_path / "h0.png"), (14, 8.4))
    assert not _has_colour(rgb0, laser, tol=3, min_px=3000)
    assert not _has_colour(rgb0, accel, tol=3, min_px=3000)
    # the ±2σ bands: a wide σ on blade 2's θ shows as the band's grey
    sig = {k: {n: np.full(t.size, 1e-5) for n in ("beta", "zeta", "theta")} for k in blades}
    sig[2]["theta"][:] = np.radians(1.0)
    rgb_s = _png(plot_blade_histories(t, blades, [], tmp_path / "hs.png", sigma=sig),
                 (14, 8.4))
    grey = _blend("#000000", 0.18)
    assert _has_colour(rgb_s, grey, tol=6, min_px=3000)
    assert not _has_colour(rgb0, grey, tol=6, min_px=3000)
    # a blade without estimates is said, not drawn empty
    one = {2: {n: np.full(t.size, np.nan) for n in ("beta", "zeta", "theta")}}
    _png(plot_blade_histories(t, one, faults, tmp_path / "h1.png"), (14, 2.7), min_colours=10)


@pytest.mark.slow
def test_tpp_histories_and_trace(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    t = _time(30.0)
    ramp = np.clip((t - 10) / 5, 0, 1)
    coeffs = {"beta_0": np.radians(3.5 - 0.5 * ramp) + rng.normal(0, 1e-4, t.size),
              "beta_1c": np.radians(0.2 + 1.8 * ramp) + rng.normal(0, 1e-4, t.size),
              "beta_1s": np.radians(0.1 - 0.9 * ramp) + rng.normal(0, 1e-4, t.size)}
    used = np.full(t.size, 15)
    used[8000:9000] = 11  # blades 1, 2, 4
    rgb = _png(plot_tpp(t, coeffs, tmp_path / "tpp.png", blades_used=used), (13, 7.5))
    assert _has_colour(rgb, _blend("#ff9f1c", 0.25))  # the three-blade rows shaded
    lag = {f"zeta_{s}": v for s, v in zip(("0", "1c", "1s"), coeffs.values(), strict=True)}
    _png(plot_tpp(t, lag, tmp_path / "lag.png", axis="zeta"), (13, 7.5))


@pytest.mark.slow
def test_spectra_and_spectrogram(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    t = _time(40.0)
    blades = _blade_angles(rng, t)
    blades[2]["beta"][12_000:13_000] = np.nan
    _png(plot_spectra(FS, blades, OMEGA, tmp_path / "s.png", cutoff_hz=10.3), (11, 7.5))
    _png(plot_spectrogram(t, blades[1]["beta"], FS, OMEGA, tmp_path / "sg.png"), (11, 4.2))
    short = {1: {"beta": np.zeros(10), "zeta": np.zeros(10)}}
    assert plot_spectra(FS, short, OMEGA, tmp_path / "s0.png").is_file()


@pytest.mark.slow
def test_scale_evidence(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    ev, fits = {}, {}
    for k in (1, 2):
        for c in CHANNELS:
            n = 600
            tt = np.sort(rng.uniform(0, 30, n))
            pred = 40 + 10 * np.sin(tt * 27) if c.startswith("f") else 5 * np.cos(tt * 27)
            kk = 1.3 if k == 2 else 1.0 + 0.01 * rng.normal()
            read = kk * pred + 0.2 + rng.normal(0, 0.03, n)
            ev[(k, c)] = Evidence(tt, pred, read)
            fits[(k, c)] = ScaleFit(kk, 0.2, 3e-4)
    faults = [FaultSpan(1, "accel", "f2", "inconsistent", 10.0, 12.0)]
    rgb = _png(plot_scale_evidence(ev, fits, tmp_path / "e.png", blades=[1, 2, 3],
                                   faults=faults), (14, 9.6))
    # the far-from-1 titles are red (#c00000)
    assert _has_colour(rgb, np.array([192.0, 0.0, 0.0]), tol=30, min_px=50)
    fits2 = {key: ScaleFit(1.0, 0.2) for key in fits}
    rgb2 = _png(plot_scale_evidence(ev, fits2, tmp_path / "e2.png"), (14, 6.6))
    assert not _has_colour(rgb2, np.array([192.0, 0.0, 0.0]), tol=30, min_px=50)


def test_health_timeline_colours(tmp_path: Path) -> None:
    t = _time(20.0, fs=100.0)
    ok = np.zeros(t.size, dtype=np.int64)
    bad = ok.copy()
    bad[500:900] = 2
    bad[1200:1300] = 1
    systems = {"blade 1 laser": bad, "blade 1 accelerometers": ok, "blade 2 laser": ok,
               "blade 2 accelerometers": ok}
    rgb = _png(plot_health(t, systems, tmp_path / "health.png"), (13, 3.4), min_colours=10)

    def px(name: str) -> np.ndarray:
        return np.array([int(HEALTH_COLORS[name][i:i + 2], 16) for i in (1, 3, 5)], float)

    # the failed stretch is 20 % of one of four bars; the legend patch adds a little
    red = np.abs(rgb.astype(float) - px("failed")).max(axis=-1) <= 2
    green = np.abs(rgb.astype(float) - px("ok")).max(axis=-1) <= 2
    assert red.sum() > 0 and green.sum() > 0
    assert 0.03 < red.sum() / green.sum() < 0.12
    rgb_ok = _png(plot_health(t, {k: ok for k in systems}, tmp_path / "h2.png"), (13, 3.4),
                  min_colours=10)
    red_ok = np.abs(rgb_ok.astype(float) - px("failed")).max(axis=-1) <= 2
    assert red_ok.sum() < 0.05 * red.sum()  # only the legend's patch


def test_consistency_plot(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    starts = np.arange(0, 30, 0.1)
    q, summ = {}, {}
    for k in (1, 2):
        for c in CHANNELS:
            x = rng.chisquare(6, starts.size) / 6
            x[rng.uniform(size=starts.size) < 0.05] = np.nan
            if (k, c) == (2, "f2"):
                x[200:230] = 400.0  # an inconsistent accelerometer
            q[(k, c)] = x
            summ[(k, c)] = ChiSquareStats(1.0, 6.0, 10.0, 30 if (k, c) == (2, "f2") else 0)
    faults = [FaultSpan(2, "accel", "f2", "inconsistent", 20.0, 23.4)]
    _png(plot_consistency(starts, q, summ, tmp_path / "c.png", faults=faults), (14, 5.6))


@pytest.mark.slow
def test_calibration_surfaces(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a synthetic hangar run: distances a smooth invertible function of the set angles
    rng = np.random.default_rng(10)
    n = 300
    ang = np.column_stack([rng.uniform(-0.1, 0.25, n), rng.uniform(-0.1, 0.1, n),
                           rng.uniform(-0.1, 0.4, n)])
    b, z, th = ang.T
    d = np.column_stack([0.12 + 0.10 * b + 0.02 * th + 0.01 * b**2,
                         0.11 + 0.08 * z - 0.03 * th,
                         0.10 + 0.05 * th + 0.02 * b + 0.01 * z * th])
    d += rng.normal(0, 1e-6, d.shape)
    hangar = HangarData(np.ones(n, dtype=np.int64), ang, d)
    cal = fit_calibration(hangar, order=2)
    import rascal_reduce.plots.calibration as pc

    figs = []
    real = pc.save
    monkeypatch.setattr(pc, "save", lambda fig, p: (figs.append(fig), real(fig, p))[1])
    _png(plot_blade_surfaces(cal.blades[1], ang, d, tmp_path / "cal.png", note="a test"),
         (15, 9.5))
    # readable at the report's width (about 900 px for 15 in): titles of 16 pt, at most
    # four ticks on each 3-D axis (issue 26: crowded ticks, titles about 6 px high)
    fig = figs[0]
    surfaces = [a for a in fig.axes if a.name == "3d"]
    hists = [a for a in fig.axes if a.name != "3d"]
    assert len(surfaces) == 3 and len(hists) == 3
    for a in fig.axes:
        assert a.title.get_fontsize() >= 16
    for a in surfaces:
        for axis in (a.xaxis, a.yaxis, a.zaxis):
            lo, hi = axis.get_view_interval()
            assert sum(lo <= v <= hi for v in axis.get_ticklocs()) <= 5
    _png(plot_surface(cal.blades[1], "theta", ang, d, tmp_path / "one.png"), (11, 4.8))


def test_figure4_of_a_causal_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A causal run has no smoother (all NaN): its figure 4 is the laser against the
    causal filter, with the filter's ±2σ band and its delay in the zoom, not two blank
    axes saying there is no stretch of the three (issue 26)."""
    import rascal_reduce.plots.figure4 as f4

    t = _time(20.0)
    t_ns = (1_772_445_600_000_000_000 + t * 1e9).astype(np.int64)
    laser = np.radians(3 + 2 * np.cos(OMEGA * t))
    causal = np.radians(3 + 2 * np.cos(OMEGA * (t - 0.052)))
    sigma = np.full(t.size, np.radians(0.01))
    figs = []
    real_save = f4.save
    monkeypatch.setattr(f4, "save", lambda fig, p: (figs.append(fig), real_save(fig, p))[1])
    fig4 = Figure4(1, t_ns, laser, causal, np.full(t.size, np.nan), 52.0, OMEGA, sigma)
    _png(plot_figure4(fig4, tmp_path / "f4c.png"), (9, 10.5))
    top, resid, zoom = figs[0].axes[:3]
    texts = [x.get_text() for a in (top, resid, zoom) for x in a.texts]
    assert not any("no stretch" in x for x in texts)
    labels = [ln.get_label() for ln in top.get_lines()]
    assert labels == ["causal filter (6-pole prefilter)", "laser"]
    # the traces drawn are the data, in degrees
    drawn = top.get_lines()[0].get_ydata()
    i0 = np.searchsorted((t_ns - t_ns[0]) * 1e-9, top.get_lines()[0].get_xdata()[0])
    assert np.allclose(drawn, np.degrees(causal)[i0:i0 + drawn.size])
    # the residual panel: where the two systems disagree, with the filter's ±2σ about 0
    d = next(ln for ln in resid.get_lines() if ln.get_label().startswith("causal filter − laser"))
    assert np.allclose(d.get_ydata(), np.degrees(causal - laser)[i0:i0 + drawn.size])
    legend = [x.get_text() for x in resid.get_legend().get_texts()]
    assert any(x.startswith("causal filter ±2σ (2σ ≈ 0.0200°)") for x in legend), legend
    assert zoom.get_title() == ("Zoom: the causal filter lags the laser by 52.0 ms (a causal "
                                "run: no smoother)")


def test_spectrogram_colours_span_the_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                           ) -> None:
    """The spectrogram's colour scale runs from the data's 1st percentile to their peak:
    a flap with the smoother's band ending at 2.5/rev (its PSD 10⁻¹⁰ of the peak above)
    keeps its harmonics above 2.2/rev distinguishable, not one black (issue 26)."""
    import rascal_reduce.plots.spectra as sp

    figs = []
    real = sp.save
    monkeypatch.setattr(sp, "save", lambda fig, p: (figs.append(fig), real(fig, p))[1])
    rng = np.random.default_rng(5)
    t = _time(40.0)
    rev_hz = OMEGA / (2 * np.pi)
    x = sum(np.radians(a) * np.cos(2 * np.pi * m * rev_hz * t)
            for m, a in ((1, 2.0), (2, 0.3), (3, 1e-4), (4, 3e-5))) + 1e-9 * rng.normal(size=t.size)
    plot_spectrogram(t, x, FS, OMEGA, tmp_path / "sg.png")
    mesh = figs[0].axes[0].collections[0]
    S = np.ma.compressed(mesh.get_array())
    assert mesh.norm.vmin == pytest.approx(np.percentile(S[S > 0], 1.0), rel=1e-9)
    assert mesh.norm.vmax == pytest.approx(S.max(), rel=1e-12)
    assert mesh.norm.vmin < 1e-12 * mesh.norm.vmax  # the 3/rev and 4/rev lines in the scale


def test_figure4_writes_a_small_delay_in_microseconds() -> None:
    """Figure 4's zoom names the delay in ms to 0.1 ms, and below 0.1 ms in µs, so the
    real-time mode's few µs do not read "-0.0 ms"."""
    from rascal_reduce.plots.figure4 import delay_text

    assert delay_text(52.04) == "52.0 ms"
    assert delay_text(-1.26) == "-1.3 ms"
    assert delay_text(0.0079) == "8 µs"
    assert delay_text(-0.0002) == "0 µs"
    assert delay_text(-0.03) == "-30 µs"
