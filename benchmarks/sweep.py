"""Throughput of `manikin sweep`: tasks per second with 1 and 2 local Dask workers against a
plain in-process loop of the same tasks, and Dask's per-task overhead.

Two task kinds, measured side by side in each round (medians over rounds are printed):

* ``reach`` — campaign tasks (manikin.experiments.campaign.reach_task, 0.3 s simulated):
  the real workload, CPU-bound (its speed depends on what else runs on the machine);
* ``sleep`` — 1 s sleeps: no CPU, so the difference to N × 1 s is the engine's own overhead
  (scheduling, pickling, the Parquet part written per task), unaffected by other users.

The cluster is started once per worker count (its start-up is reported apart), each sweep
writes its parts into a temporary folder.  Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/sweep.py --rounds 3 --tasks 8
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from manikin.experiments import sweep as sw


def _spec(kind: str, n: int, seed: int) -> sw.SweepSpec:
    if kind == "sleep":
        doc = {
            "sweep": {"name": "bench_sleep", "experiment": "sleep", "seed": seed},
            "fixed": {"seconds": 1.0},
            "random": {"draws": n, "seed": {"integers": [0, 10**9]}},
        }
    else:
        doc = {
            "sweep": {"name": "bench_reach", "experiment": "reach", "seed": seed},
            "fixed": {"dt": 1e-3, "duration": 0.3, "architecture": "plain"},
            "grid": {"scenario": ["table", "wall"], "model": ["manikin_m50", "arm"]},
            "random": {
                "draws": max(1, n // 4),
                "K": {"uniform": [150.0, 600.0]},
                "seed": {"integers": [0, 10**9]},
            },
        }
    return sw.spec_from_dict(doc)


def _loop(spec: sw.SweepSpec) -> float:
    t0 = time.perf_counter()
    for t in sw.expand(spec):
        sw.execute(t.index, t.task_id, t.experiment, t.params)
    return time.perf_counter() - t0


def _dask(spec: sw.SweepSpec, client) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sw.run_sweep(spec, Path(d) / "o", client=client, plots=False)
        return time.perf_counter() - t0


def _summary(res: dict, slope: dict, startup: float, kinds: list[str]) -> dict:
    """Medians per kind: per-task seconds and tasks/s (loop, 1 and 2 workers), Dask/loop."""
    out: dict = {"cluster_startup_s_both": startup}
    if "sleep" in kinds:
        out["sleep_marginal_s_per_task"] = {w: statistics.median(v) for w, v in slope.items()}
    for kind, row in res.items():
        loop = statistics.median(row["loop_s"])
        d1 = statistics.median(row["dask1_s"])
        d2 = statistics.median(row["dask2_s"])
        ratio1 = statistics.median(
            x / y for x, y in zip(row["dask1_s"], row["loop_s"], strict=True)
        )
        out[kind] = {
            "tasks_per_sweep": row["n"][0],
            "per_task_s_loop": loop,
            "per_task_s_dask_1_worker": d1,
            "per_task_s_dask_2_workers": d2,
            "tasks_per_s_loop": 1 / loop,
            "tasks_per_s_1_worker": 1 / d1,
            "tasks_per_s_2_workers": 1 / d2,
            "median_ratio_dask1_over_loop": ratio1,
            "overhead_per_task_s_dask1": d1 - loop,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--tasks", type=int, default=8, help="tasks per sweep (reach: multiple of 4)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--kinds", default="reach,sleep", help="comma-separated: reach, sleep")
    a = ap.parse_args()
    from distributed import Client

    t0 = time.perf_counter()
    clusters = {w: sw.local_cluster(w) for w in (1, 2)}
    clients = {w: Client(c) for w, c in clusters.items()}
    startup = time.perf_counter() - t0
    # warm the workers (imports, numba cache, model loads) and this process
    kinds = a.kinds.split(",")
    for kind in [k for k in kinds if k == "reach"]:
        warm = _spec(kind, 4, 999)
        _loop(warm)
        for c in clients.values():
            _dask(warm, c)
    res: dict[str, dict[str, list[float]]] = {k: {} for k in kinds}
    slope: dict[int, list[float]] = {1: [], 2: []}
    for r in range(a.rounds):
        if "sleep" in kinds:  # per-task cost without the sweep's fixed cost: slope n → 3n
            for w, c in clients.items():
                t_n = _dask(_spec("sleep", a.tasks, 100 + r), c)
                t_3n = _dask(_spec("sleep", 3 * a.tasks, 200 + r), c)
                slope[w].append((t_3n - t_n) / (2 * a.tasks))
        for kind in kinds:
            spec = _spec(kind, a.tasks, r)
            n = len(sw.expand(spec))
            row = res[kind]
            if kind == "reach":
                row.setdefault("loop_s", []).append(_loop(spec) / n)
            else:
                row.setdefault("loop_s", []).append(1.0)  # a sleep costs its 1 s
            for w, c in clients.items():
                row.setdefault(f"dask{w}_s", []).append(_dask(spec, c) / n)
            row.setdefault("n", []).append(n)
    for c in clients.values():
        c.close()
    for c in clusters.values():
        c.close()
    out = _summary(res, slope, startup, kinds)
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"cluster start-up (1- and 2-worker clusters): {startup:.1f} s")
    for kind in kinds:
        o = out[kind]
        print(
            f"{kind:5s} ({o['tasks_per_sweep']} tasks/sweep, medians of {a.rounds}): "
            f"loop {o['tasks_per_s_loop']:.3f} task/s, 1 worker {o['tasks_per_s_1_worker']:.3f}, "
            f"2 workers {o['tasks_per_s_2_workers']:.3f}; dask(1)/loop = "
            f"{o['median_ratio_dask1_over_loop']:.3f} "
            f"(overhead {1000 * o['overhead_per_task_s_dask1']:.0f} ms/task)"
        )
    if "sleep" in kinds:
        m = out["sleep_marginal_s_per_task"]
        print(
            "1 s sleeps, marginal cost of one more task (slope between n and 3n tasks, without "
            f"the sweep's fixed start/summary cost): 1 worker {m[1]:.3f} s "
            f"(overhead {100 * (m[1] - 1.0):.1f} %), 2 workers {m[2]:.3f} s per task "
            f"(ideal 0.5 s)"
        )


if __name__ == "__main__":
    main()
