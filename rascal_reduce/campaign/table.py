"""The campaign table: one row per flight, as ``campaign.parquet``, ``campaign.csv`` and
``campaign.html`` with trend plots across flights (``docs/campaign.md``)."""

from __future__ import annotations

import html
import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from rascal_reduce.core.files import atomic_write_bytes
from rascal_reduce.physics.sensors import ACCEL_CHANNELS as CHANNELS

log = logging.getLogger(__name__)

DEG = 180.0 / np.pi
#: the first columns, in this order; the per-blade ones follow
FIRST = ("id", "file", "tags", "status", "error", "duration_s", "accel_rate_hz",
         "laser_rate_hz", "truncated", "n_faults", "causal_delay_ms", "fingerprint", "wall_s",
         "peak_rss_mb")


def row_from_outputs(dest: Path) -> dict[str, Any]:
    """What a flight's reduced folder says about it, for its campaign row."""
    try:
        doc = orjson.loads((dest / "summary.json").read_bytes())
    except (OSError, orjson.JSONDecodeError) as exc:
        return {"error": f"{dest}/summary.json unreadable ({exc})"}
    inp = doc.get("input", {})
    rates = inp.get("rates_hz", {})
    row: dict[str, Any] = {
        "duration_s": inp.get("duration_s"),
        "accel_rate_hz": rates.get("/blade/1/accel"),
        "laser_rate_hz": rates.get("/blade/1/laser"),
        "truncated": bool(inp.get("truncated", False)),
        "causal_delay_ms": doc.get("causal_delay_ms"),
    }
    faults = doc.get("faults", [])
    row["n_faults"] = len(faults)
    for kind, n in sorted(Counter(f.get("kind", "?") for f in faults).items()):
        row[f"faults_{kind}"] = n
    for k, chans in sorted(doc.get("accelerometers", {}).items()):
        for c in CHANNELS:
            e = chans.get(c, {})
            row[f"scale_factor_{k}_{c}"] = e.get("scale_factor")
            row[f"residual_rms_{k}_{c}"] = e.get("residual_rms_m_s2")
    try:
        import pyarrow.parquet as pq

        t = pq.read_table(dest / "tpp.parquet", columns=["beta_0", "beta_1c", "beta_1s"])
        for name in t.column_names:
            v = t.column(name).to_numpy(zero_copy_only=False) * DEG
            ok = np.isfinite(v)
            row[f"{name}_mean_deg"] = float(v[ok].mean()) if ok.any() else None
            row[f"{name}_std_deg"] = float(v[ok].std()) if ok.any() else None
    except Exception as exc:  # an old or damaged folder: the row says so
        row["error"] = f"{dest}/tpp.parquet unreadable ({exc})"
    return row


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    rest = sorted({k for r in rows for k in r} - set(FIRST))
    return [*FIRST, *rest]


def write_campaign(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """``OUT/campaign.parquet``, ``OUT/campaign.csv`` and ``OUT/campaign.html``, each
    written atomically; rows in the order given."""
    import pandas as pd

    cols = _columns(rows)
    df = pd.DataFrame([{c: r.get(c) for c in cols} for r in rows], columns=cols)
    for c in df.columns:  # mixed None/number columns become floats; text stays text
        if c not in ("id", "file", "tags", "status", "error", "fingerprint"):
            df[c] = pd.to_numeric(df[c], errors="coerce")
    written = []
    pq_path = out / "campaign.parquet"
    atomic_write_bytes(pq_path, df.to_parquet(index=False))
    written.append(pq_path)
    csv_path = out / "campaign.csv"
    atomic_write_bytes(csv_path, df.to_csv(index=False).encode())
    written.append(csv_path)
    written.append(_write_html(out, df))
    return written


def _write_html(out: Path, df: Any) -> Path:
    """The table and the trend plots, as one static page with its PNGs beside it."""
    from rascal_reduce.core.files import atomic_output_dir

    plots_dir = out / "campaign-plots"
    with atomic_output_dir(plots_dir, overwrite=True) as tmp:
        pngs = trend_plots(df, tmp)
    cells = []
    show = [c for c in ("id", "status", "error", "duration_s", "n_faults", "causal_delay_ms",
                        "wall_s", "peak_rss_mb") if c in df.columns]
    sf_cols = [c for c in df.columns if c.startswith("scale_factor_")]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in show + sf_cols)
    for _, r in df.iterrows():
        tds = []
        for c in show:
            v = r[c]
            cls = f' class="{html.escape(str(v))}"' if c == "status" else ""
            tds.append(f"<td{cls}>{html.escape(_fmt(v))}</td>")
        for c in sf_cols:
            v = r[c]
            far = isinstance(v, float) and np.isfinite(v) and abs(v - 1.0) > 0.05
            tds.append(f'<td{" class=far" if far else ""}>{html.escape(_fmt(v, 4))}</td>')
        cells.append("<tr>" + "".join(tds) + "</tr>")
    counts = df["status"].value_counts().to_dict() if "status" in df else {}
    figs = "".join(f'<figure><img src="campaign-plots/{p.name}" alt="{html.escape(cap)}">'
                   f"<figcaption>{html.escape(cap)}</figcaption></figure>" for p, cap in pngs)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>rascal-reduce campaign</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }}
th {{ background: #eee; }}
td.failed {{ background: #f8d0d0; }} td.partial {{ background: #fbe8b0; }}
td.skipped {{ color: #777; }} td.far {{ background: #fbe8b0; font-weight: bold; }}
figure {{ display: inline-block; margin: 0.5em; }} img {{ max-width: 900px; }}
</style></head><body>
<h1>Campaign: {len(df)} flights</h1>
<p>{html.escape(", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))}.
Scale factors more than 5 % from 1 are highlighted.</p>
<table><tr>{head}</tr>{"".join(cells)}</table>
<h2>Trends across flights</h2>{figs}
</body></html>"""
    path = out / "campaign.html"
    atomic_write_bytes(path, page.encode())
    return path


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def trend_plots(df: Any, folder: Path) -> list[tuple[Path, str]]:
    """Scale factors, laser-against-accelerometer residuals and fault counts against the
    flights, in campaign order: where instrumentation drift shows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    x = np.arange(len(df))
    ids = [str(i) for i in df["id"]]
    out = []

    def finish(fig: Any, ax: Any, name: str, caption: str) -> None:
        ax.set_xticks(x, ids, rotation=60, ha="right", fontsize=8)
        ax.set_xlim(-0.5, len(df) - 0.5)  # the first and last flights off the axis edges
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        p = folder / name
        fig.savefig(p, dpi=150)
        plt.close(fig)
        out.append((p, caption))

    for prefix, ylabel, name, caption in (
            ("scale_factor_", "scale factor [-]", "scale-factors.png",
             "Accelerometer scale factors per flight (1 = no error); colour: the blade, "
             "line and marker: the channel"),
            ("residual_rms_", "residual RMS [m/s²]", "residuals.png",
             "Laser-against-accelerometer residual RMS per sensor and flight; colour: the "
             "blade, line and marker: the channel")):
        cols = [c for c in df.columns if c.startswith(prefix)]
        if not cols:
            continue
        fig, ax = plt.subplots(figsize=(9, 5.5))
        for c in cols:
            blade, _, chan = c.removeprefix(prefix).partition("_")
            color, (ls, marker) = _blade_color(blade), _CHANNEL_STYLE.get(chan, ("-", "o"))
            ax.plot(x, df[c].to_numpy(dtype=float), ls=ls, marker=marker, ms=5, lw=1.0,
                    color=color, label=f"blade {blade} {chan}")
        ax.set_ylabel(ylabel)
        ax.set_xlabel("flight")
        ax.legend(ncol=4, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.28))
        finish(fig, ax, name, caption)
    fcols = [c for c in df.columns if c.startswith("faults_")]
    fig, ax = plt.subplots(figsize=(9, 3.5))
    bottom = np.zeros(len(df))
    for c in fcols:
        v = np.nan_to_num(df[c].to_numpy(dtype=float))
        ax.bar(x, v, bottom=bottom, label=c.removeprefix("faults_"))
        bottom += v
    ax.set_ylabel("faults [count]")
    ax.set_xlabel("flight")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: whole ticks
    if fcols and bottom.any():
        ax.legend(fontsize=8)
    else:
        ax.set_ylim(0, 1)
        ax.text(0.5, 0.5, f"no faults in any of the {len(df)} flights", ha="center",
                va="center", transform=ax.transAxes, fontsize=11)
    finish(fig, ax, "faults.png", "Faults found per flight, by kind")
    return out


#: a channel's line style and marker in the campaign plots (the colour is the blade's)
_CHANNEL_STYLE = {"f1": ("-", "o"), "f2": ("--", "s"), "l1": (":", "^"), "l2": ("-.", "D")}


def _blade_color(blade: str) -> str:
    """Blade k's colour in the campaign plots: the default cycle's k-th."""
    try:
        k = int(blade)
    except ValueError:
        k = 0
    return f"C{(k - 1) % 10}"
