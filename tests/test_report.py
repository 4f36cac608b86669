"""``rascal-reduce report``: :func:`rascal_reduce.report.build_report` end to end.

A real reduced folder is made once: the simulator's 40-s ``faults`` flight (seed 3)
through ``run``. Its report is built once and checked against the simulator's truth
(``truth.json``: the blade whose accelerometers read 30 % high, and ``truth.parquet``:
the rotor speed), against ``summary.json`` (faults, scale factors, delay) and against
the PNGs themselves. A small hand-made folder covers the errors, ``--overwrite`` and the
captions of what cannot be drawn. The page is rendered with headless Chromium (installed
with apt-get when missing, else the test is skipped with the reason): the screenshot must
not be blank, and every image must have loaded at its PNG's own width.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import os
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
from PIL import Image

from rascal_reduce.cli import main
from rascal_reduce.config import load_config, shipped_config_path
from rascal_reduce.errors import InputError, OutputExistsError
from rascal_reduce.pipeline import run_flight
from rascal_reduce.report import build_report, rotor_speed_from_mbc
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

N_BLADES = 4
CHANNELS = ("f1", "f2", "l1", "l2")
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


def test_summary_table_against_the_truth(flight: tuple[Path, Path], report: Path) -> None:
    sim, out = flight
    summary = json.loads((out / "summary.json").read_text())
    truth = json.loads((sim / "truth.json").read_text())
    text = report.read_text(encoding="utf-8")
    page = _parse(report)
    meta = summary["input"]["metadata"]
    assert html.escape(meta["flight_id"]) in text
    assert html.escape(summary["input"]["file"]) in text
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


def test_rotor_speed_is_recovered_from_the_outputs(flight: tuple[Path, Path]) -> None:
    """No output has an Ω column; the report recovers it from blades and tpp. Oracle: the
    simulator's true rotor speed over the same rows."""
    sim, out = flight
    blades = pd.read_parquet(out / "blades.parquet")
    tpp = pd.read_parquet(out / "tpp.parquet")
    t = blades["t_ns"].to_numpy()
    b = {k: {a: blades[f"{a}_{k}"].to_numpy() for a in ("beta", "zeta")}
         for k in range(1, N_BLADES + 1)}
    om = rotor_speed_from_mbc(t, b, {c: tpp[c].to_numpy() for c in tpp.columns}, N_BLADES)
    truth = pd.read_parquet(sim / "truth.parquet", columns=["t_ns", "omega"])
    inside = (truth["t_ns"] >= t[0]) & (truth["t_ns"] <= t[-1])
    assert om == pytest.approx(float(truth["omega"][inside].mean()), rel=2e-5)


def test_rotor_speed_synthetic_exact() -> None:
    """Four blades from known multi-blade coordinates and ψ = Ω t + ψ0: exact Ω, also with
    one blade left out (a three-blade least-squares row)."""
    rng = np.random.default_rng(12)
    n = 5000
    t_ns = (T0_NS + np.arange(n) * 1_000_000).astype(np.int64)
    t = np.arange(n) * 1e-3
    omega = 26.8
    psi = omega * t + 0.4
    tpp = {f"beta_{s}": np.radians(v + 0.1 * rng.normal(size=n).cumsum() / 100)
           for s, v in (("0", 3.0), ("1c", 1.5), ("1s", -0.7), ("d", 0.1))}
    blades = {k: {"beta": tpp["beta_0"] + tpp["beta_1c"] * np.cos(psi + (k - 1) * np.pi / 2)
                  + tpp["beta_1s"] * np.sin(psi + (k - 1) * np.pi / 2)
                  + tpp["beta_d"] * (-1.0) ** (k - 1)} for k in range(1, 5)}
    assert rotor_speed_from_mbc(t_ns, blades, tpp, 4) == pytest.approx(omega, rel=1e-9)
    used = np.full(n, 0b1011)  # blades 1, 2 and 4; β_d is then NaN in tpp
    tpp3 = dict(tpp, beta_d=np.full(n, np.nan), blades_used=used)
    b3 = {k: {"beta": blades[k]["beta"] - tpp["beta_d"] * (-1.0) ** (k - 1)}
          for k in range(1, 5)}
    assert rotor_speed_from_mbc(t_ns, b3, tpp3, 4) == pytest.approx(omega, rel=1e-9)
    few = {k: {"beta": v["beta"][:10]} for k, v in blades.items()}
    assert np.isnan(rotor_speed_from_mbc(t_ns[:10], few, {c: v[:10] for c, v in tpp.items()},
                                         4))  # too few rows to say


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
    # drawn from blades.parquet alone; Ω falls back to nothing (no tpp, configuration gone)
    assert page.imgs == ["histories.png"]
    for what in ("the run had --no-plots", "no tpp.parquet", "rotor speed unknown",
                 "no evidence.parquet", "no health.parquet", "no consistency.parquet",
                 "gone-cal.toml cannot be read"):
        assert what in text, what
    # metadata is escaped, never markup
    assert "T&lt;1&gt;&amp;&quot;x&quot;" in text and "T<1>" not in text
    assert "truncated" in text and "5.000 s from the first row" in text
    assert page.far_cells == 4  # blade 2's four channels at 1.3


def test_hangar_csv_not_found_is_a_caption(tmp_path: Path) -> None:
    """A readable calibration with no hangar CSV beside it, nor beside the flight: the
    calibration section says so instead of failing."""
    from rascal_reduce.calibration import shipped_calibration_path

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
    """Debian's headless Chromium, installed with apt-get when missing (as root, with a
    timeout); skipped with the reason when it cannot be had."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe:
        return exe
    if shutil.which("apt-get") is None or os.geteuid() != 0:
        pytest.skip("chromium is not installed and cannot be installed here (needs root and "
                    "apt-get): the browser render of the report is not checked")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    why = ""
    for cmd in (["apt-get", "install", "-y", "chromium"], ["apt-get", "update"],
                ["apt-get", "install", "-y", "chromium"]):
        try:
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        except (subprocess.TimeoutExpired, OSError) as exc:
            pytest.skip(f"chromium unavailable: {' '.join(cmd)} did not finish ({exc})")
        if cmd[1] == "install" and r.returncode == 0:
            break
        why = (r.stderr.strip().splitlines() or ["?"])[-1]
    exe = shutil.which("chromium")
    if not exe:
        pytest.skip(f"chromium unavailable: apt-get install -y chromium failed ({why})")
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
