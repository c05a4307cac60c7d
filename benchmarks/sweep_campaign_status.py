"""Figures of a (possibly unfinished) reliability campaign folder, read from its persisted rows.

Prints how many of the spec's tasks have a row, the status counts, each checked figure's
maximum and the tasks over a bound (with seeds), the infeasible tasks and the constraints they
name, the errors, the task CPU time (``cpu_s``: the task's own CPU, robust to a loaded host) and
the extrapolated time of the whole spec on N idle cores (Σ CPU of the spec / N, from the mean
CPU per task of each grid cell, since an unfinished run covers the cells evenly).  Usage::

    PYTHONPATH=src .venv/bin/python benchmarks/sweep_campaign_status.py /path/to/campaign \\
        [--spec reliability] [--cores 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import defaultdict
from pathlib import Path

from manikin.experiments import sweep as sw


def status(out: Path, spec_name: str, cores: int) -> dict:
    spec = sw.load_spec(spec_name)
    tasks = sw.expand(spec)
    rows = sw.read_rows(out)
    summ = sw.summarize(spec, rows)
    # each worker's first task (its lowest index: tasks are handed out in the spec's order)
    # also paid the worker's warm-up (imports, numba compilation or cache load, model loads)
    first: dict[str, int] = {}
    for r in rows:
        w = r.get("worker") or ""
        first[w] = min(first.get(w, r["index"]), r["index"])
    warm = {i for i in first.values()}
    warm_cpu = [r["cpu_s"] for r in rows if r["index"] in warm and isinstance(r["cpu_s"], float)]
    cells: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        if isinstance(r.get("cpu_s"), float) and r["index"] not in warm:
            cells[(r["p.scenario"], r["p.model"], r["p.architecture"])].append(r["cpu_s"])
    n_cell: dict[tuple, int] = defaultdict(int)
    for t in tasks:
        n_cell[(t.params["scenario"], t.params["model"], t.params["architecture"])] += 1
    cpu = [c for v in cells.values() for c in v]
    total_cpu = sum(statistics.mean(cells[k]) * n for k, n in n_cell.items() if cells.get(k))
    covered = all(cells.get(k) for k in n_cell)
    walls = [r["wall_s"] for r in rows if isinstance(r.get("wall_s"), float)]
    return {
        "folder": str(out),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "n_spec_tasks": len(tasks),
        "n_rows": len(rows),
        "status": summ["status"],
        "max": {k: summ["figures"].get(k, {}).get("max") for k in spec.checks},
        "violations": summ["violations"],
        "infeasible": summ["infeasible"],
        "warm_up_tasks_cpu_s": warm_cpu,
        "cpu_s_median": statistics.median(cpu) if cpu else None,
        "cpu_s_mean": statistics.mean(cpu) if cpu else None,
        "wall_s_median": statistics.median(walls) if walls else None,
        "cells_covered": f"{sum(1 for k in n_cell if cells.get(k))} of {len(n_cell)}",
        "extrapolated_minutes_on_idle_cores": (total_cpu / cores / 60) if covered else None,
        "cores": cores,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--spec", default="reliability")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    s = status(a.out, a.spec, a.cores)
    if a.json:
        print(json.dumps(s, indent=2, default=str))
        return
    print(f"{s['n_rows']} of {s['n_spec_tasks']} tasks have a row ({s['date_utc']} UTC)")
    print(f"status: {s['status']}")
    for k, v in s["max"].items():
        n = sum(1 for x in s["violations"] if x["check"] == k)
        print(f"  max {k} = {v}  ({n} tasks over the bound)")
    for x in s["violations"]:
        print(f"  over a bound: task {x['task_id']} seed {x['seed']} {x['check']} = {x['value']}")
    for x in s["infeasible"]:
        print(f"  infeasible: task {x['task_id']} seed {x['seed']}: {x['message'][:200]}")
    print(
        f"task CPU: median {s['cpu_s_median']:.3f} s, mean {s['cpu_s_mean']:.3f} s; task wall "
        f"median {s['wall_s_median']:.2f} s; cells covered {s['cells_covered']} (without each "
        f"worker's first task, which paid its warm-up: {s['warm_up_tasks_cpu_s']} s CPU)"
    )
    if s["extrapolated_minutes_on_idle_cores"] is not None:
        print(
            f"extrapolated whole campaign on {s['cores']} idle cores: "
            f"{s['extrapolated_minutes_on_idle_cores']:.1f} min (CPU only, no engine overhead)"
        )


if __name__ == "__main__":
    main()
