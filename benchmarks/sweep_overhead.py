"""Per-task overhead of `manikin sweep` on Dask against a plain loop, for tasks of ≥ 1 s.

The same tasks run, interleaved round by round (the order of the four modes rotates), as

* ``loop``  — a bare Python loop of :func:`manikin.experiments.sweep.execute` (no persistence);
* ``sync``  — ``run_sweep(scheduler="synchronous")``: the loop plus one Parquet part per task;
* ``dask1`` — ``run_sweep`` on a warm :func:`~manikin.experiments.sweep.local_cluster` of 1 worker;
* ``dask2`` — the same on 2 workers;
* ``dask1c`` — 1 worker with ``chunk=4`` (4 tasks per Dask task: fewer scheduler round trips).

Per mode and round it records the wall time of the task phase (first submit → last part
persisted: ``SweepResult.seconds``, without the sweep's fixed start / summary cost), and from
the rows each task's wall and CPU time *inside* the process that ran it (``wall_s``,
``cpu_s``).  It prints, as medians over rounds of ratios taken within a round:

* ``dask1 / loop`` — the wall time of the task phase per task; its excess over 1 is the
  overhead a user sees (engine + persistence + the worker process being another process);
* ``engine share`` — ``1 − Σ wall_s / T`` for 1 worker: the part of the wall time in which the
  worker was not running a task (scheduling, transfer, waiting for the client);
* ``task wall in worker / in loop`` and ``task CPU in worker / in loop`` — whether a task runs
  slower inside a worker (its event loop, heartbeats) than in the loop;
* 2 workers: throughput and speed-up over the loop.

Tasks: campaign reach tasks (``reach_task``) of ``--duration`` s simulated (0.6 s: 1–2 s of CPU
each), or ``--kind sleep``: 1 s sleeps (no CPU; the overhead unmixed with CPU contention).
Usage::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sweep_overhead.py \\
        --rounds 4 --tasks 8
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from manikin.experiments import sweep as sw


def _spec(kind: str, n: int, seed: int, duration: float) -> sw.SweepSpec:
    if kind == "sleep":
        doc = {
            "sweep": {"name": "ovh_sleep", "experiment": "sleep", "seed": seed},
            "fixed": {"seconds": 1.0},
            "random": {"draws": n, "seed": {"integers": [0, 10**9]}},
        }
    else:
        doc = {
            "sweep": {"name": "ovh_reach", "experiment": "reach", "seed": seed},
            "fixed": {"dt": 1e-3, "duration": duration},
            "grid": {
                "scenario": ["table", "wall"],
                "architecture": ["plain", "virtual_mechanism"],
            },
            "random": {
                "draws": max(1, n // 4),
                "model": {"choice": ["manikin_f05", "manikin_m50", "manikin_m95", "arm"]},
                "K": {"uniform": [150.0, 600.0]},
                "seed": {"integers": [0, 10**9]},
            },
        }
    return sw.spec_from_dict(doc)


def _loop(spec: sw.SweepSpec) -> tuple[float, list[dict]]:
    tasks = sw.expand(spec)
    t0 = time.perf_counter()
    rows = [sw.execute(t.index, t.task_id, t.experiment, t.params) for t in tasks]
    return time.perf_counter() - t0, rows


def _sweep(spec: sw.SweepSpec, **kw) -> tuple[float, list[dict], float]:
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        res = sw.run_sweep(spec, Path(d) / "o", plots=False, **kw)
        return res.seconds, res.rows, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--tasks", type=int, default=8, help="tasks per sweep (multiple of 4)")
    ap.add_argument("--kind", default="reach", choices=("reach", "sleep"))
    ap.add_argument("--duration", type=float, default=0.6, help="simulated s per reach task")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from distributed import Client

    t0 = time.perf_counter()
    clusters = {w: sw.local_cluster(w) for w in (1, 2)}
    clients = {w: Client(c) for w, c in clusters.items()}
    startup = time.perf_counter() - t0
    warm = _spec(a.kind, 4, 999, a.duration)  # imports, numba cache, model loads everywhere
    _loop(warm)
    for c in clients.values():
        _sweep(warm, client=c)
    modes = ("loop", "sync", "dask1", "dask2", "dask1c")
    rec: dict[str, list[dict]] = {m: [] for m in modes}
    la0 = os.getloadavg()
    for r in range(a.rounds):
        spec = _spec(a.kind, a.tasks, r, a.duration)
        order = modes[r % 5 :] + modes[: r % 5]
        for mode in order:
            client_cpu = float("nan")
            if mode == "loop":
                T, rows = _loop(spec)
            elif mode == "sync":
                T, rows, client_cpu = _sweep(spec, scheduler="synchronous")
            elif mode == "dask1c":
                T, rows, client_cpu = _sweep(spec, client=clients[1], chunk=4)
            else:
                T, rows, client_cpu = _sweep(spec, client=clients[int(mode[-1])])
            assert all(x["status"] == "ok" for x in rows), [x["error"] for x in rows]
            rec[mode].append(
                {
                    "T": T,
                    "n": len(rows),
                    "wall": sum(x["wall_s"] for x in rows),
                    "cpu": sum(x["cpu_s"] for x in rows),
                    "client_cpu": client_cpu,
                }
            )
    la1 = os.getloadavg()
    for c in clients.values():
        c.close()
    for c in clusters.values():
        c.close()

    def med(f) -> float:
        return statistics.median(f(i) for i in range(a.rounds))

    L, S, D1, D2, D1C = (rec[m] for m in modes)
    out = {
        "kind": a.kind,
        "tasks_per_sweep": L[0]["n"],
        "rounds": a.rounds,
        "load_average_start_end": [la0[0], la1[0]],
        "cluster_startup_s_both": startup,
        "loop_s_per_task": med(lambda i: L[i]["T"] / L[i]["n"]),
        "loop_task_cpu_s": med(lambda i: L[i]["cpu"] / L[i]["n"]),
        "dask1_s_per_task": med(lambda i: D1[i]["T"] / D1[i]["n"]),
        "dask2_s_per_task": med(lambda i: D2[i]["T"] / D2[i]["n"]),
        "ratio_sync_over_loop": med(lambda i: S[i]["T"] / L[i]["T"]),
        "ratio_dask1_over_loop": med(lambda i: D1[i]["T"] / L[i]["T"]),
        "engine_share_dask1": med(lambda i: 1.0 - D1[i]["wall"] / D1[i]["T"]),
        "ratio_dask1_chunk4_over_loop": med(lambda i: D1C[i]["T"] / L[i]["T"]),
        "engine_share_dask1_chunk4": med(lambda i: 1.0 - D1C[i]["wall"] / D1C[i]["T"]),
        "task_wall_worker_over_loop": med(lambda i: D1[i]["wall"] / L[i]["wall"]),
        "task_cpu_worker_over_loop": med(lambda i: D1[i]["cpu"] / L[i]["cpu"]),
        "speedup_dask2_over_loop": med(lambda i: L[i]["T"] / D2[i]["T"]),
        "client_cpu_s_per_task_dask1": med(lambda i: D1[i]["client_cpu"] / D1[i]["n"]),
        "client_cpu_s_per_task_sync_minus_loop": med(
            lambda i: (S[i]["client_cpu"] - L[i]["cpu"]) / S[i]["n"]
        ),
        "raw": rec,
    }
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"{a.kind}: {out['tasks_per_sweep']} tasks/sweep, {a.rounds} interleaved rounds, load "
        f"{la0[0]:.1f} → {la1[0]:.1f}; cluster start-up {startup:.1f} s"
    )
    print(
        f"  loop {out['loop_s_per_task']:.3f} s/task (task CPU {out['loop_task_cpu_s']:.3f} s); "
        f"dask 1 worker {out['dask1_s_per_task']:.3f} s/task; 2 workers "
        f"{out['dask2_s_per_task']:.3f} s/task"
    )
    print(
        f"  medians of per-round ratios: sync/loop {out['ratio_sync_over_loop']:.3f}, "
        f"dask1/loop {out['ratio_dask1_over_loop']:.3f}, engine share (1 worker) "
        f"{out['engine_share_dask1']:.3f}, task wall worker/loop "
        f"{out['task_wall_worker_over_loop']:.3f}, task CPU worker/loop "
        f"{out['task_cpu_worker_over_loop']:.3f}, speed-up 2 workers/loop "
        f"{out['speedup_dask2_over_loop']:.2f}; chunk=4: dask1/loop "
        f"{out['ratio_dask1_chunk4_over_loop']:.3f}, engine share "
        f"{out['engine_share_dask1_chunk4']:.3f}"
    )
    print(
        f"  client CPU per task: dask1 {1000 * out['client_cpu_s_per_task_dask1']:.1f} ms, "
        f"synchronous persistence {1000 * out['client_cpu_s_per_task_sync_minus_loop']:.1f} ms"
    )


if __name__ == "__main__":
    main()
