"""Motion-capture speed, side by side with the recordings' own durations.

* C3D: the tennis serve (50 Hz, 1092 frames, 39 markers) tracked by the calibrated manikin
  (15 marker-cluster ports, first-order plant, Euler, ``substeps`` per frame) with joint limits
  and floor contacts (``--compare``: also the previous configuration, alternating); CPU time
  (``time.process_time``, not wall: the development machine is
  shared) and wall time of the tracking loop, per frame and as a real-time factor
  (recording duration / CPU time).  The calibration (model generation) is timed apart.
  ``--repeat`` runs the loop several times and quotes the median.
* BVH: parsing the CMU 01_01 file (2752 frames, 31 joints) with the numpy reader, pybvh and
  bvhio, each ``--repeat`` times, median wall time.

Run ``python benchmarks/mocap.py`` (table) or ``--json``; ``--end S`` tracks only [0, S] s.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap"


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


#: The configuration before the speed work (h = 2.5 ms, explicit springs, the scene's floor box
#: through the collision checker), run side by side with the default for the ratio.
PREVIOUS = {"substeps": 8, "spring": "explicit", "floor": "box"}


def bench_c3d(end: float | None, repeat: int, substeps: int | None, compare: bool) -> dict:
    from manikin.inputs.mocap.c3d import read_c3d
    from manikin.inputs.mocap.calibration import calibrate
    from manikin.inputs.mocap.markerset import load_markerset
    from manikin.inputs.mocap.run import summarize
    from manikin.inputs.mocap.tracking import TrackingOptions, track

    rec = read_c3d(DATA / "kinematics_tennis_serve.c3d")
    if end is not None:
        rec = rec.window(0, end)
    ms = load_markerset("plug_in_gait")
    t0 = time.perf_counter()
    cal = calibrate(rec, ms)
    t_cal = time.perf_counter() - t0
    track(rec.window(0, 0.2), cal)  # compile the kernels outside the timing
    configs = {"default": {"substeps": substeps}}
    if compare:
        configs["previous"] = PREVIOUS
    runs: dict[str, list] = {k: [] for k in configs}
    last = {}
    for _ in range(repeat):  # alternate the configurations: same load for both
        for name, kw in configs.items():
            tr = track(rec, cal, options=TrackingOptions(**kw))
            m = tr.metadata["mocap"]
            runs[name].append((m["cpu_time_s"], m["wall_time_s"]))
            last[name] = tr
    n = rec.n_frames
    out = {
        "file": "kinematics_tennis_serve.c3d",
        "frames": n,
        "rate_hz": rec.rate,
        "recording_duration_s": rec.duration,
        "calibration_s": t_cal,
        "repeat": repeat,
    }
    for name, rr in runs.items():
        cpu = statistics.median(r[0] for r in rr)
        wall = statistics.median(r[1] for r in rr)
        s = summarize(last[name])
        out[name] = {
            "options": configs[name],
            "substeps": last[name].metadata["parameters"]["substeps"],
            "cpu_s": cpu,
            "wall_s": wall,
            "cpu_ms_per_frame": 1e3 * cpu / n,
            "wall_ms_per_frame": 1e3 * wall / n,
            "real_time_factor_cpu": rec.duration / cpu,
            "real_time_factor_wall": rec.duration / wall,
            "max_penetration_mm": 1e3 * s["contacts"]["max_penetration_m"],
            "energy_relative_residual": s["energy_balance"]["relative_residual"],
        }
    if compare:
        out["cpu_ratio_previous_over_default"] = statistics.median(
            p[0] / d[0] for p, d in zip(runs["previous"], runs["default"], strict=True)
        )
    return out


def bench_bvh(repeat: int) -> dict:
    from manikin.inputs.mocap.bvh import read_bvh

    path = DATA / "cmu_01_01.bvh"
    out: dict = {"file": path.name}

    def timed(fn) -> float:
        ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return statistics.median(ts)

    out["manikin_s"] = timed(lambda: read_bvh(path))
    try:
        import pybvh

        out["pybvh_s"] = timed(lambda: pybvh.read_bvh_file(str(path)))
    except ImportError:
        out["pybvh_s"] = None
    try:
        import bvhio

        out["bvhio_readAsBvh_s"] = timed(lambda: bvhio.readAsBvh(str(path)))
    except ImportError:
        out["bvhio_readAsBvh_s"] = None
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--end", type=float, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--substeps", type=int, default=None, help="default: h <= 10 ms")
    ap.add_argument(
        "--compare", action="store_true", help=f"also the previous configuration {PREVIOUS}"
    )
    a = ap.parse_args()
    res = {
        "machine": cpu_name(),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "load_average": os.getloadavg(),
        "c3d": bench_c3d(a.end, a.repeat, a.substeps, a.compare),
        "bvh": bench_bvh(a.repeat),
    }
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    c, b = res["c3d"], res["bvh"]
    print(f"{res['machine']}, {res['date_utc']} UTC, load {res['load_average']}")
    print(
        f"C3D {c['file']}: {c['frames']} frames, {c['recording_duration_s']:.2f} s recorded; "
        f"calibration {c['calibration_s']:.2f} s"
    )
    for name in ("default", "previous"):
        if name not in c:
            continue
        d = c[name]
        print(
            f"  {name} {d['options']}: {d['substeps']} sub-steps; tracking CPU {d['cpu_s']:.2f} s "
            f"({d['cpu_ms_per_frame']:.2f} ms/frame, {d['real_time_factor_cpu']:.2f}x real "
            f"time), wall {d['wall_s']:.2f} s ({d['real_time_factor_wall']:.2f}x); max "
            f"penetration {d['max_penetration_mm']:.2f} mm, energy residual "
            f"{d['energy_relative_residual']:.1e}"
        )
    if "cpu_ratio_previous_over_default" in c:
        ratio = c["cpu_ratio_previous_over_default"]
        print(f"  CPU ratio previous / default (median): {ratio:.2f}")
    print(
        f"BVH {b['file']}: manikin {b['manikin_s']:.3f} s, pybvh {b['pybvh_s']}, "
        f"bvhio {b['bvhio_readAsBvh_s']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
