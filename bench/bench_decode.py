"""Benchmark: decode speed and peak memory of ``read_flight``.

Writes a flight of ``minutes`` minutes like the aircraft's (4 blades: accelerometers
1 kHz x 4 fields, lasers 500 Hz x 3, azimuth 1 kHz, hub force 200 Hz; random values,
jittered sample times, zstd chunks) in both ICD encodings to a temporary folder, then
measures in one run:

- ``read_flight`` speed in samples/s, where a *sample* is one value of one value field
  (``t_ns`` and ``dt_ns`` are not counted), best of ``repeat`` runs: with the default
  workers (one per CPU: the parallel read) and serially (``workers=1``, the reference);
- a "bare decode" baseline, the simplest honest decoder: ``mcap``'s ``make_reader``
  ``iter_messages`` + ``orjson.loads`` per message (JSON) or the ``mcap_protobuf``
  decoder (protobuf), values collected in lists and one ``np.array`` per field;
- peak memory of a read, in a fresh subprocess: RSS high-water mark (``VmHWM``
  of ``/proc/self/status``; ``resource.getrusage``'s ``ru_maxrss`` would include the
  parent's across fork + exec) minus the RSS after imports, and the ``tracemalloc`` peak,
  both against the bytes of the decoded arrays; for the parallel read, of the process
  that calls it (its workers' memory is their own and freed when the read ends).

Run ``python bench/bench_decode.py [minutes]``; :func:`run` returns the numbers as a dict.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rascal_reduce.flightlog import FlightWriter, read_flight
from rascal_reduce.flightlog.schemas import (
    ACCEL,
    AZIMUTH,
    AZIMUTH_TOPIC,
    HUB_FORCE,
    HUB_FORCE_TOPIC,
    LASER,
    accel_topic,
    laser_topic,
)

T_START_NS = 1_700_000_000_000_000_000
SEGMENT_S = 10

#: speed targets, samples/s (one sample = one value of one value field)
TARGET_JSON = 5e6
TARGET_PROTOBUF = 20e6


def _topics(n_blades: int = 4) -> list[tuple[str, tuple[str, ...], float]]:
    out = []
    for k in range(1, n_blades + 1):
        out.append((accel_topic(k), ACCEL.fields, 1000.0))
        out.append((laser_topic(k), LASER.fields, 500.0))
    out.append((AZIMUTH_TOPIC, AZIMUTH.fields, 1000.0))
    out.append((HUB_FORCE_TOPIC, HUB_FORCE.fields, 200.0))
    return out


def write_flight(path: Path, minutes: float, encoding: str, seed: int = 0) -> int:
    """Write the benchmark flight; returns the number of samples (values) written."""
    rng = np.random.default_rng(seed)
    n_values = 0
    n_seg = int(np.ceil(minutes * 60 / SEGMENT_S))
    with FlightWriter(path, encoding=encoding, metadata={"flight_id": "bench"}) as w:
        for s in range(n_seg):
            seg_t0 = T_START_NS + s * SEGMENT_S * 1_000_000_000
            series = {}
            for topic, fields, rate_hz in _topics():
                n = int(SEGMENT_S * rate_hz)
                step_ns = int(1e9 / rate_hz)
                t = seg_t0 + np.arange(n, dtype=np.int64) * step_ns
                t += rng.integers(0, step_ns // 10, n)  # clock jitter
                series[topic] = (t, {f: rng.normal(size=n) for f in fields})
                n_values += n * len(fields)
            w.write_segment(series)
    return n_values


def _bare_decode(path: Path, encoding: str) -> int:
    """The simplest honest decoder: per message decode, per field lists, one np.array."""
    from mcap.reader import make_reader

    cols: dict[tuple[str, str], list] = {}
    with open(path, "rb") as f:
        if encoding == "json":
            import orjson

            for _schema, channel, message in make_reader(f).iter_messages():
                d = orjson.loads(message.data)
                for k, v in d.items():
                    if k != "t0_ns":
                        cols.setdefault((channel.topic, k), []).extend(v)
        else:
            from mcap_protobuf.decoder import DecoderFactory

            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, channel, _m, msg in reader.iter_decoded_messages():
                for fd, v in msg.ListFields():
                    if fd.name != "t0_ns":
                        cols.setdefault((channel.topic, fd.name), []).extend(v)
    arrays = {
        k: np.array(v, dtype=np.int64 if k[1] == "dt_ns" else np.float64) for k, v in cols.items()
    }
    return sum(a.size for k, a in arrays.items() if k[1] != "dt_ns")


def _timed(fn, repeat: int) -> tuple[float, object]:
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


_MEM_CHILD = r"""
import json, sys, tracemalloc
def status_kib(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0
from rascal_reduce.flightlog import read_flight
import numpy as np
mode, path, workers = sys.argv[1], sys.argv[2], int(sys.argv[3])
base = status_kib("VmRSS")
if mode == "tracemalloc":
    tracemalloc.start()
fl = read_flight(path, workers=workers)
decoded = sum(td.t_ns.nbytes + sum(v.nbytes for v in td.fields.values())
              + td.block_t0_ns.nbytes + td.block_start.nbytes for td in fl.topics.values())
out = {"decoded_bytes": decoded}
if mode == "tracemalloc":
    out["tracemalloc_peak_bytes"] = tracemalloc.get_traced_memory()[1]
else:
    out["rss_base_bytes"] = base * 1024
    # VmHWM, not getrusage's ru_maxrss: that one keeps the parent's high-water mark
    # across fork + exec
    out["rss_peak_bytes"] = status_kib("VmHWM") * 1024
print(json.dumps(out))
"""


def _memory(path: Path, workers: int = 0) -> dict:
    res: dict = {}
    for mode in ("rss", "tracemalloc"):
        proc = subprocess.run(
            [sys.executable, "-c", _MEM_CHILD, mode, str(path), str(workers)],
            capture_output=True,
            text=True,
            check=True,
        )
        res.update(json.loads(proc.stdout))
    dec = res["decoded_bytes"]
    res["rss_over_base_bytes"] = res["rss_peak_bytes"] - res["rss_base_bytes"]
    res["rss_ratio"] = res["rss_over_base_bytes"] / dec
    res["tracemalloc_ratio"] = res["tracemalloc_peak_bytes"] / dec
    return res


def run(minutes: float = 10, repeat: int = 3, bare: bool = True, memory: bool = True) -> dict:
    """Write the benchmark flight in both encodings and measure reading it.

    Parameters
    ----------
    minutes : float
        Flight length.
    repeat : int
        Timed reads per encoding; the best is reported.
    bare : bool
        Also time the bare-decode baseline (slow: about a minute for 10 minutes).
    memory : bool
        Also measure peak memory in subprocesses.

    Returns
    -------
    dict
        Per encoding: file size, samples, ``read_flight`` seconds and samples/s (default
        workers; ``serial_*``: ``workers=1``), the baseline's, their ratio, whether the
        target is met (by the serial read: the target is per core), and the memory
        figures of both.
    """
    out: dict = {"minutes": minutes, "sample": "one value of one value field"}
    with tempfile.TemporaryDirectory(prefix="rascal-bench-") as tmp:
        for encoding, target in (("json", TARGET_JSON), ("protobuf", TARGET_PROTOBUF)):
            path = Path(tmp) / f"flight-{encoding}.mcap"
            t = time.perf_counter()
            n_values = write_flight(path, minutes, encoding)
            res: dict = {
                "file_bytes": path.stat().st_size,
                "samples": n_values,
                "write_s": round(time.perf_counter() - t, 3),
            }
            secs, fl = _timed(lambda p=path: read_flight(p), repeat)
            got = sum(td.n_samples * len(td.fields) for td in fl.topics.values())  # type: ignore[attr-defined]
            assert got == n_values, (got, n_values)
            del fl
            ssecs, _ = _timed(lambda p=path: read_flight(p, workers=1), repeat)
            res["read_s"] = round(secs, 4)
            res["read_samples_per_s"] = round(n_values / secs)
            res["serial_read_s"] = round(ssecs, 4)
            res["serial_read_samples_per_s"] = round(n_values / ssecs)
            res["target_samples_per_s"] = target
            res["target_met"] = n_values / ssecs >= target
            if bare:
                bsecs, bn = _timed(lambda p=path, e=encoding: _bare_decode(p, e), 1)
                assert bn == n_values
                res["bare_s"] = round(bsecs, 3)
                res["bare_samples_per_s"] = round(n_values / bsecs)
                res["speedup_vs_bare"] = round(bsecs / secs, 1)
            if memory:
                res["memory"] = _memory(path)
                res["serial_memory"] = _memory(path, workers=1)
            out[encoding] = res
    return out


def format_lines(res: dict) -> list[str]:
    """One line per encoding, for ``make bench``."""
    lines = []
    for enc in ("json", "protobuf"):
        r = res.get(enc)
        if not r:
            continue
        line = (f"{enc}: read_flight {r['read_samples_per_s'] / 1e6:.1f} M samples/s "
                f"({r['read_s']:.2f} s; serially {r['serial_read_samples_per_s'] / 1e6:.1f} "
                f"M/s, {r['serial_read_s']:.2f} s, target {r['target_samples_per_s'] / 1e6:.0f} "
                f"M/s {'met' if r['target_met'] else 'NOT met'}), {r['samples'] / 1e6:.2f} M "
                "samples")
        if "bare_s" in r:
            line += (f"; bare decode {r['bare_samples_per_s'] / 1e6:.1f} M/s, "
                     f"ratio bare/ours {r['speedup_vs_bare']:.1f}x")
        if "memory" in r:
            line += (f"; peak RSS above baseline {r['memory']['rss_ratio']:.2f}x decoded arrays "
                     f"(serially {r['serial_memory']['rss_ratio']:.2f}x)")
        lines.append(line)
    return lines


if __name__ == "__main__":
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10
    print(json.dumps(run(minutes), indent=2))
