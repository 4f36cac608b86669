"""Laser calibration (docs/calibration.md): fit, check, round trip, errors.

Oracles: a known polynomial (exact recovery), the simulator's exact laser geometry
(held-out accuracy inside the flight envelope), and the fit's own statistics.
"""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.core.errors import CalibrationError
from rascal_reduce.physics.calibration import (
    ANGLES,
    HangarData,
    apply_calibration,
    check_calibration,
    design_matrix,
    exponents,
    fit_calibration,
    load_calibration,
    parse_calibration,
    read_hangar_csv,
    require_blades,
    to_toml,
)
from rascal_reduce.sim import lasers
from rascal_reduce.sim.hangar import hangar_points, write_hangar_csv

DEG = np.pi / 180


@pytest.fixture(scope="module")
def rig():
    geoms = {k: lasers.rascal_laser_geometry(k) for k in (1, 2, 3, 4)}
    df = hangar_points(geoms, rng=np.random.default_rng(0))
    return geoms, df


def _hangar(df) -> HangarData:
    return HangarData(df["blade"].to_numpy(np.int64),
                      df[["beta_rad", "zeta_rad", "theta_rad"]].to_numpy(),
                      df[["d1_m", "d2_m", "d3_m"]].to_numpy())


def _held_out(geom, rng, n=4000):
    env = lasers.FLIGHT_ENVELOPE
    ang = np.column_stack([rng.uniform(*env.beta_rad, n), rng.uniform(*env.zeta_rad, n),
                           rng.uniform(*env.theta_rad, n)])
    d = lasers.laser_distances(geom, ang[:, 0], ang[:, 1], ang[:, 2])
    return ang, d + rng.normal(0.0, 10e-6, d.shape)


def test_known_quadratic_is_recovered_exactly():
    rng = np.random.default_rng(3)
    d = rng.uniform(0.05, 0.2, size=(300, 3))
    z = (d - d.mean(0)) / d.std(0)
    exps = exponents(2)
    assert exps.shape == (10, 3)  # the paper's full quadratic
    coef = rng.normal(0, 0.1, size=(10, 3))
    ang = design_matrix(z, exps) @ coef
    cal = fit_calibration(HangarData(np.ones(300, np.int64), ang, d), order=2)
    for i, name in enumerate(ANGLES):
        np.testing.assert_allclose(cal.blades[1].angles[name].coefficients, coef[:, i],
                                   atol=1e-11)


def test_auto_picks_a_lower_order_when_data_are_exactly_quadratic():
    rng = np.random.default_rng(4)
    d = rng.uniform(0.05, 0.2, size=(400, 3))
    z = (d - d.mean(0)) / d.std(0)
    ang = design_matrix(z, exponents(2)) @ rng.normal(0, 0.1, size=(10, 3))
    ang += rng.normal(0, 1e-5, ang.shape)
    cal = fit_calibration(HangarData(np.ones(400, np.int64), ang, d), order="auto")
    assert {f.order for f in cal.blades[1].angles.values()} == {2}


@pytest.mark.parametrize(("order", "limits_deg"), [
    ("auto", (0.01, 0.01, 0.01)),
    (2, (0.05, 0.025, 0.025)),
])
def test_held_out_accuracy_in_flight_envelope(rig, order, limits_deg):
    geoms, df = rig
    cal = fit_calibration(_hangar(df), order=order)
    rng = np.random.default_rng(11)
    for k, geom in geoms.items():
        ang, d = _held_out(geom, rng)
        got = apply_calibration(cal.blades[k], d, 0.03, 0.25)
        assert not got.outside_envelope.any()
        for i, name in enumerate(ANGLES):
            rms = np.sqrt(np.mean((getattr(got, name) - ang[:, i]) ** 2)) / DEG
            assert rms <= limits_deg[i], (k, name, rms)


def test_round_trip_gives_same_angles(tmp_path, rig):
    geoms, df = rig
    cal = fit_calibration(_hangar(df))
    p = tmp_path / "cal.toml"
    p.write_text(to_toml(cal))
    again = load_calibration(p)
    d = _held_out(geoms[2], np.random.default_rng(2), 500)[1]
    a = apply_calibration(cal.blades[2], d, 0.03, 0.25)
    b = apply_calibration(again.blades[2], d, 0.03, 0.25)
    for name in ANGLES:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert again.provenance["software_version"]
    assert len(again.sha256) == 64


def test_check_on_fitting_data_reproduces_fit_rms(rig):
    _, df = rig
    h = _hangar(df)
    cal = fit_calibration(h)
    res = check_calibration(cal, h)
    for k in (1, 2, 3, 4):
        for name in ANGLES:
            assert res[k][name].rms_rad == pytest.approx(cal.blades[k].angles[name].fit_rms_rad,
                                                         rel=1e-9)
            assert not res[k][name].drifted


def test_check_flags_a_drifted_calibration(rig):
    geoms, df = rig
    h = _hangar(df)
    cal = fit_calibration(h)
    shifted = HangarData(h.blade, h.angles_rad, h.d_m + np.array([3e-4, 0, 0]))  # a 0.3 mm knock
    res = check_calibration(cal, shifted)
    assert any(res[k][n].drifted for k in res for n in ANGLES)


def test_invalid_and_out_of_envelope_samples_are_flagged(rig):
    geoms, df = rig
    cal = fit_calibration(_hangar(df))
    bc = cal.blades[1]
    d = lasers.laser_distances(geoms[1], np.array([0.05, 0.05, 0.05, 0.05]),
                               np.array([0.02] * 4), np.array([0.2] * 4))
    d[1, 0] = np.nan
    d[2, 1] = 0.0  # lost reflection: below laser_min_m
    d[3] = bc.d_max_m + 5 * bc.d_margin_m + 0.001  # far beyond the calibrated envelope
    d[3] = np.minimum(d[3], 0.249)
    got = apply_calibration(bc, d, 0.03, 0.25)
    assert got.invalid.tolist() == [False, True, True, False]
    assert got.outside_envelope.tolist() == [False, False, False, True]
    assert np.isfinite(got.beta[0]) and np.all(np.isnan(got.beta[1:]))


def test_csv_errors_name_column_and_row(tmp_path, rig):
    _, df = rig
    p = tmp_path / "h.csv"
    df.drop(columns=["d2_m"]).to_csv(p, index=False)
    with pytest.raises(CalibrationError, match="missing column 'd2_m'"):
        read_hangar_csv(p)
    bad = df.astype({"d3_m": object}).copy()
    bad.loc[5, "d3_m"] = "abc"
    bad.to_csv(p, index=False)
    with pytest.raises(CalibrationError, match=r"line 7, column 'd3_m': non-numeric value 'abc'"):
        read_hangar_csv(p)
    write_hangar_csv(df, p)
    assert read_hangar_csv(p).d_m.shape == (len(df), 3)


def test_too_few_and_degenerate_points():
    rng = np.random.default_rng(5)
    d = rng.uniform(0.05, 0.2, size=(12, 3))
    ang = rng.normal(size=(12, 3))
    with pytest.raises(CalibrationError, match="blade 1: 12 hangar points are too few"):
        fit_calibration(HangarData(np.ones(12, np.int64), ang, d), order=4)
    with pytest.raises(CalibrationError, match="blade 1: 12 hangar points are too few"):
        fit_calibration(HangarData(np.ones(12, np.int64), ang, d), order="auto")
    # 40 points that are 4 distinct points repeated: degenerate for a quadratic
    dd = np.repeat(rng.uniform(0.05, 0.2, size=(4, 3)), 10, axis=0)
    with pytest.raises(CalibrationError, match="degenerate"):
        fit_calibration(HangarData(np.ones(40, np.int64), rng.normal(size=(40, 3)), dd), order=2)
    const = d.copy()
    const[:, 2] = 0.1
    with pytest.raises(CalibrationError, match="d3 does not vary"):
        fit_calibration(HangarData(np.ones(12, np.int64), ang, const), order=2)


def test_format_and_blade_errors(rig):
    _, df = rig
    cal = fit_calibration(_hangar(df), blades=[1, 2])
    import tomllib

    doc = tomllib.loads(to_toml(cal))
    doc["format"] = 2
    with pytest.raises(CalibrationError, match="unknown calibration format 2"):
        parse_calibration(doc)
    doc = tomllib.loads(to_toml(cal))
    doc["blade"]["1"]["beta"]["coefficients"] = doc["blade"]["1"]["beta"]["coefficients"][:-1]
    with pytest.raises(CalibrationError, match="wrong shape"):
        parse_calibration(doc)
    doc = tomllib.loads(to_toml(cal).replace("coefficients = [", "coefficients = [nan, ", 1))
    with pytest.raises(CalibrationError, match="wrong shape|NaN"):
        parse_calibration(doc)
    with pytest.raises(CalibrationError,
                       match="no blade 3, but the aircraft configuration has 4 blades"):
        require_blades(cal, 4)
    with pytest.raises(CalibrationError, match="no hangar points for blade 7"):
        fit_calibration(_hangar(df), blades=[7])


def test_plots_render(tmp_path, rig):
    from rascal_reduce.plots.calibration import plot_surface

    _, df = rig
    h = _hangar(df)
    cal = fit_calibration(h, blades=[1])
    ang, d = h.select(1)
    p = plot_surface(cal.blades[1], "zeta", ang, d, tmp_path / "z.png")
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000
    from matplotlib.image import imread

    img = imread(p)
    assert img.shape[0] > 400 and img[..., :3].std() > 0.05  # not a blank canvas


@pytest.mark.slow
def test_cli_fit_check_plot_and_errors(tmp_path, rig, capsys):
    from rascal_reduce.cli import main

    _, df = rig
    csv = tmp_path / "hangar.csv"
    write_hangar_csv(df, csv)
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "fit", str(csv), "--out", str(cal), "--blades", "1,2"]) == 0
    capsys.readouterr()
    assert main(["calibrate", "check", str(cal), str(csv), "--json"]) == 2  # blades 3, 4 missing
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no blade 3" in err[0]
    sub = tmp_path / "h12.csv"
    write_hangar_csv(df[df.blade <= 2], sub)
    assert main(["calibrate", "check", str(cal), str(sub), "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"blades"} and set(doc["blades"]) == {"1", "2"}
    assert set(doc["blades"]["1"]["beta"]) == {"rms_rad", "max_rad", "n"}
    fitted = load_calibration(cal)
    assert doc["blades"]["2"]["theta"]["rms_rad"] == pytest.approx(
        fitted.blades[2].angles["theta"].fit_rms_rad, rel=1e-9)
    assert main(["calibrate", "plot", str(cal), str(sub), "--out", str(tmp_path / "p")]) == 0
    assert len(list((tmp_path / "p").glob("*.png"))) == 6
    # bad input: exit 2, one line, nothing written
    bad = tmp_path / "bad.csv"
    df.drop(columns=["theta_rad"]).to_csv(bad, index=False)
    out2 = tmp_path / "never.toml"
    capsys.readouterr()
    assert main(["calibrate", "fit", str(bad), "--out", str(out2)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing column 'theta_rad'" in err[0] and str(bad) in err[0]
    assert not out2.exists()
    assert main(["calibrate", "fit", str(csv), "--out", str(cal)]) == 2  # exists
    assert main(["calibrate", "fit", str(csv), "--out", str(out2), "--blades", "x"]) == 2


def test_shipped_calibration_is_the_default_hangar_fit():
    from rascal_reduce.physics.calibration import shipped_calibration_path

    shipped = load_calibration(shipped_calibration_path())
    geoms = {k: lasers.rascal_laser_geometry(k) for k in (1, 2, 3, 4)}
    df = hangar_points(geoms, rng=np.random.default_rng([0, 7]))  # the simulator's seed-0 run
    again = fit_calibration(_hangar(df))
    for k in (1, 2, 3, 4):
        for name in ANGLES:
            np.testing.assert_allclose(shipped.blades[k].angles[name].coefficients,
                                       again.blades[k].angles[name].coefficients,
                                       atol=1e-8)  # the CSV's 9 digits
