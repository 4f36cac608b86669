"""Write ``examples/``: the README tour's ground-station exports, made from a simulated
flight (``docs/how-to/import.md``).

* ``examples/gs-export/``: one file per ICD topic (``t_ns`` and the ICD fields, SI units),
  as a ground station's per-topic export: the accelerometers as Parquet, the rest CSV;
* ``examples/gs.csv`` with ``examples/gs.toml``: one wide CSV on the accelerometers'
  clock, time in s from the start, the azimuth in degrees, the accelerometers in g and the
  laser distances in mm (empty on the rows without a laser sample), and the map that
  imports it.

Run ``.venv/bin/python tools/make_import_example.py``; the files are committed, and
``tests/test_readme.py`` imports and reduces them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight

OUT = Path(__file__).resolve().parent.parent / "examples"
DURATION_S = 6.0
G0 = 9.80665
START = "2026-03-02T10:00:00Z"


def main() -> None:
    cfg = load_config(shipped_config_path())
    sim = simulate_flight(cfg, SimulationOptions(duration_s=DURATION_S, seed=412,
                                                 scenario="maneuver"))
    per_topic = OUT / "gs-export"
    per_topic.mkdir(parents=True, exist_ok=True)
    for old in per_topic.glob("*"):
        old.unlink()
    for topic, (t, fields) in sim.series.items():
        df = pd.DataFrame({"t_ns": t, **fields})
        stem = per_topic / topic.lstrip("/").replace("/", "_")
        if topic.endswith("/accel"):  # the large ones as Parquet: any mix is fine
            df.to_parquet(stem.with_suffix(".parquet"), index=False)
        else:
            df.to_csv(stem.with_suffix(".csv"), index=False, float_format="%.9g")
    # one wide file on the blade-1 accelerometers' clock
    t_a = sim.series["/blade/1/accel"][0]
    t0 = pd.Timestamp(START).value
    wide: dict[str, np.ndarray] = {"Time": (t_a - t0) * 1e-9}
    t_psi, psi = sim.series["/rotor/azimuth"][0], sim.series["/rotor/azimuth"][1]["psi"]
    wide["PSI"] = np.degrees(np.interp(t_a, t_psi, np.unwrap(psi)) % (2 * np.pi))
    for k in range(1, cfg.n_blades + 1):
        ta, acc = sim.series[f"/blade/{k}/accel"]
        for c in ("f1", "f2", "l1", "l2"):
            wide[f"B{k}_{c.upper()}"] = np.interp(t_a, ta, acc[c]) / G0
        tl, las = sim.series[f"/blade/{k}/laser"]
        near = np.searchsorted(t_a, tl)  # each laser sample on its nearest accel row
        near = np.clip(near, 0, t_a.size - 1)
        for c in ("d1", "d2", "d3"):
            col = np.full(t_a.size, np.nan)
            col[near] = las[c] * 1e3
            wide[f"B{k}_{c.upper()}"] = col
    pd.DataFrame(wide).to_csv(OUT / "gs.csv", index=False, float_format="%.7g")
    lines = ['# the map of examples/gs.csv (docs/how-to/import.md)',
             '[flight]', 'flight_id = "F412"', 'aircraft = "RASCAL UH-60A"', '',
             '[[source]]', 'file = "gs.csv"',
             f'time = {{ column = "Time", unit = "s", start = "{START}" }}', '',
             '[source.topics."/rotor/azimuth"]', 'psi = { column = "PSI", unit = "deg" }']
    for k in range(1, cfg.n_blades + 1):
        lines += ['', f'[source.topics."/blade/{k}/accel"]']
        lines += [f'{c} = {{ column = "B{k}_{c.upper()}", unit = "g" }}'
                  for c in ("f1", "f2", "l1", "l2")]
        lines += ['', f'[source.topics."/blade/{k}/laser"]', 'drop_empty_rows = true']
        lines += [f'{c} = {{ column = "B{k}_{c.upper()}", unit = "mm" }}'
                  for c in ("d1", "d2", "d3")]
    (OUT / "gs.toml").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
