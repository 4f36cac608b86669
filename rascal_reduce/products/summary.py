"""``summary.json`` (ICD section 6, ``docs/outputs.md``): built here from the reduction's
typed results, the flight's facts, the configuration and the calibration. Pure: a
:class:`~rascal_reduce.estimation.reduce.Reduction` in, a JSON-able dict out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rascal_reduce import __version__
from rascal_reduce.estimation.accel_errors import correction
from rascal_reduce.estimation.measurements import CHANNELS
from rascal_reduce.estimation.reduce import Reduction
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AircraftConfig


def _f(x: float) -> float | None:
    """JSON-safe float: NaN and inf become null."""
    return float(x) if np.isfinite(x) else None


def summary(r: Reduction, flight: Flight, cfg: AircraftConfig, cal: Calibration,
            options: dict[str, Any]) -> dict[str, Any]:
    """``summary.json`` (ICD section 6 and ``docs/outputs.md``)."""
    accel: dict[str, Any] = {}
    for k, chans in sorted(r.accel_errors.items()):
        accel[str(k)] = {
            c: {"scale_factor": _f(chans[c].scale_factor),
                "bias_m_s2": _f(chans[c].bias_m_s2),
                "scale_factor_se": _f(chans[c].slope_se),
                "residual_rms_m_s2": _f(chans[c].residual_rms_m_s2),
                "n_used": int(chans[c].n_used),
                "status": correction(chans[c]).status}
            for c in CHANNELS}
    return {
        "accelerometers": accel,
        "faults": list(r.faults),
        "software_version": __version__,
        "mode": options.get("mode", "offline"),
        "options": options,
        "provenance": {
            "configuration": {"path": cfg.source, "sha256": cfg.sha256},
            "calibration": {"path": cal.source, "sha256": cal.sha256,
                            "hangar_sha256": cal.provenance.get("hangar_sha256", ""),
                            "created_utc": cal.provenance.get("created_utc", "")},
        },
        "input": input_facts(r, flight),
        "causal_delay_ms": _f(r.causal_delay_ms),
        "prefilter": prefilter_doc(r),
        **({"realtime": r.realtime} if r.realtime is not None else {}),
        "noise": noise_doc(r),
        "lasers": {str(k): v for k, v in sorted(r.laser_counts.items())},
        "steady_state_sigma": {str(k): v for k, v in sorted(r.sigma.items())},
        "health_s": {str(k): v for k, v in sorted(r.health_s.items())},
        "consistency": {str(k): {c: {"centre": _f(w.centre), "nu_eff": _f(w.nu_eff),
                                     "threshold": _f(w.threshold),
                                     "windows_flagged": int(w.flagged.sum())}
                                 for c, w in sorted(tests.items())}
                        for k, tests in sorted(r.consistency.items())},
        "warnings": list(r.warnings),
    }


def input_facts(r: Reduction, flight: Flight) -> dict[str, Any]:
    """``summary.json`` ``input``: the flight log's facts and the reduced span."""
    rates = {topic: 1e9 / r.periods_ns[topic] for topic, td in flight.topics.items()
             if td.n_samples > 1}
    return {
        "file": str(flight.path),
        "file_bytes": flight.file_bytes,
        "metadata": dict(flight.metadata),
        "start_ns": r.t_start_ns,
        "end_ns": r.t_end_ns,
        "duration_s": r.duration_s,
        "rates_hz": rates,
        "truncated": bool(flight.truncated),
        "recovered_until_ns": flight.recovered_until_ns,
        "lost_spans_ns": [list(s) for s in flight.lost_spans_ns],
        "ignored_topics": list(flight.ignored_topics),
        "problems": list(flight.problems),
    }


def noise_doc(r: Reduction) -> dict[str, Any]:
    """``summary.json`` ``noise`` (estimation.md §6)."""
    n = r.noise
    return {
        "method": "measurement noise: white floor of each signal's PSD above the rotor "
                  "harmonics (estimation.md §6.1), the pseudo-measurements' read in band "
                  "against the lasers where they can be (§6.1b); process noise: jerk "
                  "spectral density by "
                  "maximum innovation likelihood of the steady-state filter over a "
                  f"{n.q_window_s:g} s window (§6.2)",
        "process_jerk_psd": dict(n.process_jerk_psd),
        "likelihood_evaluations": dict(n.likelihood_evaluations),
        "accel_var_m2_s4": {str(k): v for k, v in n.accel_var.items()},
        "laser_var_rad2": {str(k): v for k, v in n.laser_var.items()},
        "R": {str(k): {a: m.tolist() for a, m in n.R[k].items()} for k in n.R},
        "R_pseudo_source": {str(k): dict(v) for k, v in n.pseudo_source.items()},
    }


def prefilter_doc(r: Reduction) -> dict[str, Any]:
    """``summary.json`` ``prefilter``: both prefilters, the hub force's source and the
    chunking (estimation.md §3, §8)."""
    pf_off, pf_causal = r.prefilters
    return {
        "mode": r.options.mode,
        "offline": {"order": pf_off.order, "cutoff_hz": pf_off.cutoff_hz, "zero_phase": True},
        "causal": {"order": pf_causal.order, "cutoff_hz": pf_causal.cutoff_hz,
                   "group_delay_ms": pf_causal.group_delay_s * 1e3},
        "hub_force": schemas.HUB_FORCE_TOPIC if r.hub_force else "ICD default (0, 0, 9.80665)",
        "chunk_s": r.options.chunk_s, **r.margins_s,
    }
