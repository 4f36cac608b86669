"""``rascal-reduce report``: :func:`rascal_reduce.products.report.build_report` end to end.

A real reduced folder is made once: the simulator's 40-s ``faults`` flight (seed 3)
through ``run``. Its report is built once and checked against the simulator's truth
(``truth.json``: the blade whose accelerometers read 30 % high, and ``truth.parquet``:
the rotor speed), against ``summary.json`` (faults, scale factors, delay) and against
the PNGs themselves. A small hand-made folder covers the errors, ``--overwrite``, the
captions of what cannot be drawn and the rotor speed read from ``tpp.parquet``. The page
is rendered with headless Chromium from ``PATH`` (``make test-deps`` installs it; without
it the test is skipped with that reason): the screenshot must not be blank, and every
image must have loaded at its PNG's own width. The tests on the real run are ``slow``.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from markupsafe import escape
from PIL import Image

from rascal_reduce.cli import main
from rascal_reduce.core.errors import InputError, OutputExistsError
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.physics.sensors import ACCEL_CHANNELS as CHANNELS
from rascal_reduce.products.pipeline import run_flight
from rascal_reduce.products.report import build_report
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

N_BLADES = 4
T0_NS = 1_772_445_600_000_000_000
#: the plots of a complete run (docs/report.md), in page order
EXPECTED_IMAGES = ["figure4.png", "histories.png", "tpp_flap.png", "tpp_lag.png",
                   "spectra.png", "spectrogram.png", "evidence.png", "health.png",
                   *(f"calibration_blade{k}.png" for k in range(1, N_BLADES + 1)),
                   "consistency.png"]


class _Page(HTMLParser):
    """The parts of index.html the tests look at."""

    def __init__(self) -> None:
        super().__init__()
        self.imgs: list[str] = []
        self.links: list[str] = []
        self.scripts = 0
        self.far_cells = 0
        self.figures: list[str] = []
        self._in_far = False
        self.far_text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src") or "")
        if tag in ("a", "link") and a.get("href"):
            self.links.append(a["href"] or "")
        if tag == "script":
            self.scripts += 1
        if tag == "figure":
            self.figures.append(a.get("id") or "")
        if tag == "td" and "far" in (a.get("class") or "").split():
            self.far_cells += 1
            self._in_far = True
            self.far_text.append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "td":
            self._in_far = False

    def handle_data(self, data: str) -> None:
        if self._in_far:
            self.far_text[-1] += data


def _parse(index: Path) -> _Page:
    p = _Page()
    p.feed(index.read_text(encoding="utf-8"))
    return p


def _quiet(fn):
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        return fn()


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The simulated faults flight and its reduced folder (``run`` with plots)."""
    cfg = load_config(shipped_config_path())
    sim = simulate_flight(cfg, SimulationOptions(duration_s=40.0, seed=3, scenario="faults"))
    folder = write_simulation(tmp_path_factory.mktemp("rep-sim") / "sim", sim, cfg)
    out = tmp_path_factory.mktemp("rep-run") / "reduced"
    _quiet(lambda: run_flight(folder / "flight.mcap", out,
                              config_path=folder / "aircraft.toml"))
    return folder, out


@pytest.fixture(scope="module")
def report(flight: tuple[Path, Path]) -> Path:
    return build_report(flight[1])


def _minimal_folder(d: Path, *, truncated: bool = True) -> Path:
    """A reduced folder with only blades.parquet and summary.json (as an older run, or
    one whose extra files were deleted), 6 s at 1 kHz, and a calibration that is gone."""
    d.mkdir(parents=True)
    rng = np.random.default_rng(11)
    n = 6000
    t = np.arange(n) / 1000.0
    cols: dict[str, np.ndarray] = {"t_ns": (T0_NS + np.arange(n) * 1_000_000).astype(np.int64)}
    for k in range(1, N_BLADES + 1):
        psi = 27.0 * t + (k - 1) * np.pi / 2
        cols[f"beta_{k}"] = np.radians(3 + 2 * np.cos(psi)) + rng.normal(0, 1e-5, n)
        cols[f"zeta_{k}"] = np.radians(1 + 0.3 * np.sin(psi))
        cols[f"theta_{k}"] = np.radians(10 + 4 * np.sin(psi))
    pq.write_table(pa.table(cols), d / "blades.parquet")
    summary = {
        "accelerometers": {str(k): {c: {"scale_factor": 1.3 if k == 2 else 1.0,
                                        "bias_m_s2": 0.0, "scale_factor_se": 1e-3}
                                    for c in CHANNELS} for k in range(1, N_BLADES + 1)},
        "faults": [{"blade": 1, "sensor": "accel", "channel": "f1", "kind": "spike",
                    "start_ns": T0_NS + 2_000_000_000, "end_ns": T0_NS + 2_000_000_000}],
        "mode": "offline",
        "provenance": {"configuration": {"path": str(d / "gone.toml"), "sha256": "ab" * 32},
                       "calibration": {"path": str(d / "gone-cal.toml"),
                                       "sha256": "cd" * 32}},
        "input": {"file": str(d / "flight.mcap"), "file_bytes": 1000,
                  "metadata": {"flight_id": "T<1>&\"x\""}, "start_ns": T0_NS,
                  "end_ns": T0_NS + (n - 1) * 1_000_000, "duration_s": (n - 1) * 1e-3,
                  "rates_hz": {"/blade/1/accel": 1000.0}, "truncated": truncated,
                  "recovered_until_ns": T0_NS + 5_000_000_000 if truncated else None},
        "causal_delay_ms": None,
        "options": {"plots": False, "figure_blade": 1},
    }
    (d / "summary.json").write_text(json.dumps(summary))
    return d


# --------------------------------------------------------------------------- the real run


@pytest.mark.slow
def test_page_has_every_plot_and_its_images_exist(flight: tuple[Path, Path], report: Path
                                                  ) -> None:
    out = flight[1]
    assert report == out / "report" / "index.html" and report.is_file()
    page = _parse(report)
    assert page.imgs == EXPECTED_IMAGES
    for src in page.imgs:
        p = out / "report" / src
        assert p.is_file() and p.parent == out / "report", src
        with Image.open(p) as im:
            assert im.format == "PNG" and abs(im.info["dpi"][0] - 150) < 0.5
    # static and self-contained: no script, no network resource, nothing outside report/
    text = report.read_text(encoding="utf-8")
    assert page.scripts == 0
    assert not re.search(r"(src|href)\s*=\s*['\"]?\s*(https?:)?//", text)
    for href in page.links:
        assert href.startswith("#") or (out / "report" / href).is_file(), href
    # every figure has a one-line caption
    assert len(re.findall(r"<figcaption>[^<\n]+</figcaption>", text)) == len(page.figures)
    # no temporary folder left beside it
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


@pytest.mark.slow
def test_summary_table_against_the_truth(flight: tuple[Path, Path], report: Path) -> None:
    sim, out = flight
    summary = json.loads((out / "summary.json").read_text())
    truth = json.loads((sim / "truth.json").read_text())
    text = report.read_text(encoding="utf-8")
    page = _parse(report)
    meta = summary["input"]["metadata"]
    assert escape(meta["flight_id"]) in text
    assert escape(summary["input"]["file"]) in text
    for what in ("configuration", "calibration"):
        assert summary["provenance"][what]["sha256"] in text
    # the highlighted scale factors are exactly the truly far ones (the 30 % blade)
    far = sorted((int(k), c) for k, chans in truth["accelerometers"].items()
                 for c, v in chans.items() if abs(v["scale_factor"] - 1) > 0.05)
    assert far and page.far_cells >= len(far)
    est = summary["accelerometers"]
    for k, c in far:
        assert f"{est[str(k)][c]['scale_factor']:.4f}" in "".join(page.far_text)
    # faults table: one row per record, with times from the first row
    n_faults = len(summary["faults"])
    assert f"{n_faults} fault records" in text
    t0 = pd.read_parquet(out / "blades.parquet", columns=["t_ns"])["t_ns"].iloc[0]
    f = summary["faults"][0]
    assert f"<td class='num'>{(f['start_ns'] - t0) * 1e-9:.3f}</td>" in text
    assert f"{summary['causal_delay_ms']:.1f} ms" in text
    assert "intact" in text
    # each blade's median 1-σ of β, ζ, θ in degrees, from blades.parquet's σ columns
    b = pd.read_parquet(out / "blades.parquet")
    assert "Median 1-σ of the estimates (deg)" in text
    for k in (1, 4):
        cells = "".join(f"<td class='num'>{np.degrees(np.nanmedian(b[f'{a}_sigma_{k}'])):.4f}"
                        "</td>" for a in ("beta", "zeta", "theta"))
        assert f"<tr><td>blade {k}</td>{cells}</tr>" in text


@pytest.mark.slow
def test_rotor_speed_is_the_written_column(flight: tuple[Path, Path], report: Path) -> None:
    """The Ω on the page (summary table and spectra caption) is the mean of the
    ``omega_rad_s`` that ``run`` wrote into tpp.parquet. Oracle: that column, read back."""
    out = flight[1]
    om = pd.read_parquet(out / "tpp.parquet", columns=["omega_rad_s"])["omega_rad_s"]
    want = f"{om[np.isfinite(om)].mean():.3f} rad/s (mean of omega_rad_s in tpp.parquet)"
    text = html.unescape(report.read_text(encoding="utf-8"))
    assert f"<th>rotor speed</th><td>{want}</td>" in text
    assert f"Ω = {want}" in text


def _write_tpp(d: Path, omega: np.ndarray | None, *, rotor: bool = True) -> None:
    """A tpp.parquet for :func:`_minimal_folder`'s blades (ψ = 27 rad/s · t), with the
    given ``omega_rad_s`` column, or (``rotor=False``) without the rotor columns, as
    ``run`` wrote it before they were added."""
    t_ns = pq.read_table(d / "blades.parquet", columns=["t_ns"]).column("t_ns").to_numpy()
    t = (t_ns - t_ns[0]) * 1e-9
    psi = 27.0 * t
    cols: dict[str, np.ndarray] = {"t_ns": t_ns}
    for axis, (a0, a1) in (("beta", (3.0, 2.0)), ("zeta", (1.0, 0.3))):
        cols[f"{axis}_0"] = np.full(t.size, np.radians(a0))
        cols[f"{axis}_1c"] = np.full(t.size, np.radians(a1 if axis == "beta" else 0.0))
        cols[f"{axis}_1s"] = np.full(t.size, np.radians(0.0 if axis == "beta" else a1))
        cols[f"{axis}_d"] = np.zeros(t.size)
    cols["blades_used"] = np.full(t.size, (1 << N_BLADES) - 1, dtype=np.int64)
    if rotor:
        cols["psi_rad"] = np.mod(psi, 2 * np.pi)
        cols["omega_rad_s"] = np.asarray(omega, dtype=np.float64)
    pq.write_table(pa.table(cols), d / "tpp.parquet")


@pytest.mark.slow
def test_rotor_speed_comes_from_tpp_not_from_the_angles(tmp_path: Path) -> None:
    """The blades turn at 27 rad/s, but tpp.parquet says Ω ≈ 25.43: the page shows the
    written Ω (a re-fit from the angles would give 27.000). An all-NaN column is "unknown",
    and then the spectra are not drawn."""
    d = _minimal_folder(tmp_path / "r")
    n = pq.read_metadata(d / "blades.parquet").num_rows
    omega = 25.4321 + 0.01 * np.sin(np.linspace(0, 20, n))
    omega[100:200] = np.nan  # rows without a rotor state do not count
    _write_tpp(d, omega)
    text = html.unescape(_quiet(lambda: build_report(d)).read_text(encoding="utf-8"))
    om = pd.read_parquet(d / "tpp.parquet", columns=["omega_rad_s"])["omega_rad_s"]
    want = f"{om.mean(skipna=True):.3f} rad/s (mean of omega_rad_s in tpp.parquet)"
    assert want.startswith("25.43")
    assert f"<th>rotor speed</th><td>{want}</td>" in text and f"Ω = {want}" in text
    assert "27.000" not in text
    d2 = _minimal_folder(tmp_path / "r2")
    _write_tpp(d2, np.full(n, np.nan))
    text = _quiet(lambda: build_report(d2)).read_text(encoding="utf-8")
    assert "rotor speed unknown (tpp.parquet&#39;s omega_rad_s is all NaN)" in text
    assert "so no per-rev axis" in text and "spectra.png" not in text


def test_tpp_without_rotor_columns_says_rerun(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A folder written before ``run`` wrote psi_rad and omega_rad_s: an InputError that
    names the file and the columns and says to re-run, before any report is written."""
    d = _minimal_folder(tmp_path / "r")
    _write_tpp(d, None, rotor=False)
    with pytest.raises(InputError) as exc:
        build_report(d)
    msg = str(exc.value)
    assert str(d / "tpp.parquet") in msg and "psi_rad, omega_rad_s" in msg
    assert "re-run `rascal-reduce run`" in msg
    assert not (d / "report").exists()
    assert sorted(p.name for p in d.iterdir()) == ["blades.parquet", "summary.json",
                                                   "tpp.parquet"]
    # the CLI: exit 2 with that one line
    assert main(["report", str(d)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "tpp.parquet" in err[0] and "rascal-reduce run" in err[0]


# --------------------------------------------------------------------------- errors, atomicity


def test_missing_inputs_are_named(tmp_path: Path) -> None:
    d = _minimal_folder(tmp_path / "r")
    (d / "blades.parquet").unlink()
    with pytest.raises(InputError, match="blades.parquet"):
        build_report(d)
    d2 = _minimal_folder(tmp_path / "r2")
    (d2 / "summary.json").unlink()
    with pytest.raises(InputError, match="summary.json"):
        build_report(d2)
    d3 = _minimal_folder(tmp_path / "r3")
    (d3 / "summary.json").write_text("{not json")
    with pytest.raises(InputError, match="summary.json"):
        build_report(d3)
    assert not (d3 / "report").exists()
    assert sorted(p.name for p in d3.iterdir()) == ["blades.parquet", "summary.json"]


@pytest.mark.slow
def test_existing_report_refused_then_overwritten(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    d = _minimal_folder(tmp_path / "r")
    old = d / "report"
    old.mkdir()
    (old / "keep.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        build_report(d)
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt"]
    # the CLI: exit 2 with one line that names the folder
    assert main(["report", str(d)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and str(old) in err[0]
    assert main(["report", str(d), "--overwrite"]) == 0
    assert "index.html" in capsys.readouterr().out
    assert not (old / "keep.txt").exists() and (old / "index.html").is_file()
    assert sorted(p.name for p in d.iterdir()) == ["blades.parquet", "report", "summary.json"]


def test_minimal_folder_says_what_it_cannot_draw(tmp_path: Path) -> None:
    d = _minimal_folder(tmp_path / "r")
    index = _quiet(lambda: build_report(d))
    text = index.read_text(encoding="utf-8")
    page = _parse(index)
    # drawn from blades.parquet alone; no tpp.parquet, so Ω is unknown and no spectra
    assert page.imgs == ["histories.png"]
    for what in ("the run had --no-plots", "no tpp.parquet", "rotor speed unknown",
                 "no evidence.parquet", "no health.parquet", "no consistency.parquet",
                 "gone-cal.toml cannot be read"):
        assert what in text, what
    # metadata is escaped (the template's autoescape), never markup
    assert str(escape('T<1>&"x"')) == "T&lt;1&gt;&amp;&#34;x&#34;"
    assert "<title>Flight report T&lt;1&gt;&amp;&#34;x&#34;</title>" in text
    assert text.count("T&lt;1&gt;&amp;&#34;x&#34;") == 3 and "T<1>" not in text
    assert "truncated" in text and "5.000 s from the first row" in text
    assert page.far_cells == 4  # blade 2's four channels at 1.3


@pytest.mark.slow
def test_hangar_csv_not_found_is_a_caption(tmp_path: Path) -> None:
    """A readable calibration with no hangar CSV beside it, nor beside the flight: the
    calibration section says so instead of failing."""
    from rascal_reduce.physics.calibration import shipped_calibration_path

    d = _minimal_folder(tmp_path / "r")
    cal = tmp_path / "cal" / "lasers.toml"
    cal.parent.mkdir()
    shutil.copy(shipped_calibration_path(), cal)
    s = json.loads((d / "summary.json").read_text())
    s["provenance"]["calibration"]["path"] = str(cal)
    (d / "summary.json").write_text(json.dumps(s))
    text = _quiet(lambda: build_report(d)).read_text(encoding="utf-8")
    assert "Not drawn: no hangar CSV found for" in text and str(cal) in text


# --------------------------------------------------------------------------- the browser

_CHECK_JS = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var out = {n: imgs.length, bad: [], widths: {}};
  imgs.forEach(function (i) {
    var src = i.getAttribute("src");
    if (!i.complete || i.naturalWidth === 0) { out.bad.push(src); }
    out.widths[src] = i.naturalWidth;
  });
  var pre = document.createElement("pre");
  pre.id = "render-check";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


@pytest.fixture(scope="session")
def chromium() -> str:
    """Headless Chromium from ``PATH``; the test is skipped when it is not installed
    (``make test-deps`` installs it). Nothing is installed here."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        pytest.skip("chromium not installed: run `make test-deps`")
    return exe


def _chromium(exe: str, profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           "--no-first-run", "--disable-dev-shm-usage", f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def _load_check(exe: str, folder: Path, profile: Path) -> dict:
    """Render ``folder/index.html`` with the load-event check added, and return its
    verdict: the number of images, those that failed, and each one's natural width."""
    page = folder / "index.html"
    page.write_text(page.read_text(encoding="utf-8").replace("</body>", _CHECK_JS + "</body>"),
                    encoding="utf-8")
    r = _chromium(exe, profile, "--virtual-time-budget=15000", "--dump-dom",
                  page.resolve().as_uri())
    m = re.search(r'<pre id="render-check">(.*?)</pre>', r.stdout, re.S)
    assert m, f"the page's load event never ran in chromium: {r.stderr[-500:]}"
    return json.loads(html.unescape(m.group(1)))


@pytest.mark.slow
def test_renders_in_chromium(chromium: str, flight: tuple[Path, Path], report: Path,
                             tmp_path: Path) -> None:
    folder = report.parent
    # 1. a screenshot of the page as built: not blank
    shot = tmp_path / "shot.png"
    r = _chromium(chromium, tmp_path / "profile", f"--screenshot={shot}",
                  "--window-size=1400,3000", report.resolve().as_uri())
    assert shot.is_file(), r.stderr[-500:]
    with Image.open(shot) as im:
        assert im.size == (1400, 3000)
        rgb = np.asarray(im.convert("RGB"))
    packed = (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) \
        | rgb[..., 2]
    assert np.unique(packed).size > 2000  # text, tables, highlighted cells, two plots
    assert np.mean(rgb.min(axis=-1) < 200) > 0.05
    # 2. every image loaded, at its PNG's own width (a copy, with the check added)
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    got = _load_check(chromium, copy, tmp_path / "profile")
    assert got["n"] == len(EXPECTED_IMAGES) and got["bad"] == []
    for src, w in got["widths"].items():
        with Image.open(folder / src) as im:
            assert w == im.size[0], src
    # 3. the check can fail: a missing PNG is reported
    broken = tmp_path / "broken"
    shutil.copytree(folder, broken)
    (broken / "health.png").unlink()
    assert _load_check(chromium, broken, tmp_path / "profile")["bad"] == ["health.png"]


@pytest.mark.slow
def test_the_report_draws_the_frequency_response_against_a_truth(tmp_path: Path,
                                                                  flight: tuple[Path, Path]
                                                                  ) -> None:
    """The frequency-response section (``report --reference truth.parquet --compare
    OTHER``): its PNG, a caption naming the truth; a reference that is not there is an
    InputError naming it; without a reference, a caption that says so and no image.
    (The page's own test, above, runs without a reference; the transfer's numbers are
    tests/test_response.py's.)"""
    from rascal_reduce.products import report as rep

    sim, reduced = flight
    inp = rep._load(reduced)
    omega, _ = rep._rotor_speed(inp)
    sec = rep._response(inp, tmp_path, omega, sim / "truth.parquet", [reduced])
    assert sec.image == "response.png" and (tmp_path / "response.png").is_file()
    assert "against truth" in sec.caption
    with pytest.raises(InputError, match="nothing.parquet"):
        rep._response(inp, tmp_path, omega, sim / "nothing.parquet", [])
    sec = rep._response(inp, tmp_path / "none", omega, None, [])
    assert sec.image is None and "no reference" in sec.caption
