"""The report's scenarios in worker processes (``manikin report --jobs N``).

:func:`run_in_workers` runs the chosen scenarios of :mod:`manikin.report.scenarios` in ``jobs``
worker processes (``spawn``: fresh interpreters, nothing inherited but the arguments; one BLAS
thread each).  Every scenario gets its own :class:`~manikin.report.scenarios.ReportContext`
(the same model, damping, seed and sizes as a serial run) whose ``store`` holds only what the
scenarios it depends on exported (:data:`~manikin.report.scenarios.SCENARIO_NEEDS`,
:data:`~manikin.report.scenarios.SCENARIO_EXPORTS`: the linearised scenario reads the
certificate's worst configuration, the eq. 4 Jacobians and the internal potential's
reference), so it starts after them.  The scenarios are deterministic functions of these
inputs: the sections, hence ``verdicts.json``, are the serial run's, number for number
(``tests/test_report_jobs.py`` compares the two files byte for byte).

An exception in an optional scenario (drill, audit, contacts) makes it "not available" with the
reason, as in a serial run; a worker process that dies does the same for the scenario it was
running (the pool is then restarted for the rest).  An exception in another scenario stops the
report, as in a serial run.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = ["default_jobs", "run_in_workers", "WORKER_ORDER", "COMPILED_KERNEL_SCENARIOS"]

#: The order in which waiting scenarios go to a free worker: roughly the longest first (CPU
#: seconds of a serial run, benchmarks/RESULTS.md), the certificate first (see
#: :data:`COMPILED_KERNEL_SCENARIOS`), eq. 4 early because the linearised scenario waits for it
#: with the certificate and the internal potential.  Keys not listed (a caller's own scenarios)
#: follow in report order.
WORKER_ORDER = (
    "certificate",
    "internal_potential",
    "eq4",
    "dynamic",
    "drill",
    "linearised",
    "contacts",
    "audit",
)

#: Scenarios that run the compiled step and constraint-stage kernels (numba, ``cache=True``).
#: On a fresh clone the first of them compiles the kernels (~25 s of CPU) and writes the cache;
#: it runs alone among them, so that the others load that cache instead of compiling the same
#: kernels at the same time in the other worker (the internal potential, eq. 4 and the audit
#: use no compiled kernel and fill the other worker meanwhile).
COMPILED_KERNEL_SCENARIOS = frozenset({"certificate", "drill", "dynamic", "contacts"})

# per worker process: the model and the BLAS limit, made once
_WORKER: dict[str, Any] = {}


def default_jobs() -> int:
    """``min(2, number of CPUs)``: the report has two long independent chains of scenarios."""
    return max(1, min(2, os.cpu_count() or 1))


def _worker_init() -> None:
    """One BLAS thread in the worker (the matrices are small, nv = 38), kept for its lifetime."""
    try:
        from threadpoolctl import threadpool_limits

        _WORKER["blas"] = threadpool_limits(limits=1, user_api="blas")
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        pass


def _worker_context(seed: int, quick: bool, n_configurations: int):
    """A fresh :class:`ReportContext` on the worker's model (loaded once per process)."""
    from manikin.model.loading import load_model
    from manikin.report.scenarios import ReportContext, default_damping

    if "model" not in _WORKER:
        model = load_model("manikin_m50", geometry=False)
        _WORKER["model"] = (model, default_damping(model)[0])
    model, B = _WORKER["model"]
    return ReportContext(model, B.copy(), seed=seed, quick=quick, n_configurations=n_configurations)


def _run_task(
    key: str,
    fn: Callable,
    seed: int,
    quick: bool,
    n_configurations: int,
    store: dict,
) -> tuple[Any, dict]:
    """In a worker: run one scenario; return its section and what it exports to later ones."""
    from manikin.report.scenarios import SCENARIO_EXPORTS, run_scenario

    ctx = _worker_context(seed, quick, n_configurations)
    ctx.store.update(store)
    sec = run_scenario(key, fn, ctx)
    exports = {k: ctx.store[k] for k in SCENARIO_EXPORTS.get(key, ()) if k in ctx.store}
    return sec, exports


def _queue_order(chosen: Sequence[tuple[str, Callable]]) -> list[tuple[str, Callable]]:
    rank = {k: i for i, k in enumerate(WORKER_ORDER)}
    return sorted(chosen, key=lambda kf: rank.get(kf[0], len(rank)))


class _Scheduler:
    """Which chosen scenario can start (its needs done), what it is given, what came back."""

    def __init__(self, chosen: Sequence[tuple[str, Callable]]):
        from manikin.report.scenarios import SCENARIO_NEEDS

        keys = {k for k, _ in chosen}
        self.fns = dict(chosen)
        self.waiting = _queue_order(chosen)
        self.needs = {k: [d for d in SCENARIO_NEEDS.get(k, ()) if d in keys] for k in keys}
        self.sections: dict[str, Any] = {}
        self.exports: dict[str, dict] = {}
        self.suspects: set[str] = set()  # lost once with a dying worker

    def ready(self) -> list[tuple[str, Callable]]:
        return [(k, f) for k, f in self.waiting if all(d in self.sections for d in self.needs[k])]

    def store_for(self, key: str) -> dict:
        store: dict = {}
        for d in self.needs[key]:
            store.update(self.exports.get(d, {}))
        return store

    def kernels_cached(self, running: dict, starting: list) -> bool:
        """Whether a scenario of :data:`COMPILED_KERNEL_SCENARIOS` may start: one of them has
        finished (the kernels are compiled and cached), or none is running or starting."""
        if any(k in COMPILED_KERNEL_SCENARIOS for k in self.sections):
            return True
        busy = [*running.values(), *(k for k, _ in starting)]
        return not any(k in COMPILED_KERNEL_SCENARIOS for k in busy)

    def take(self, key: str) -> None:
        self.waiting = [(k, f) for k, f in self.waiting if k != key]

    def finish(self, key: str, sec, exports: dict) -> None:
        self.sections[key] = sec
        self.exports[key] = exports


def _lost_worker_section(key: str, fn: Callable, exc: BaseException):
    """A scenario whose worker process died: "not available" (optional) or the error (others)."""
    from manikin.report.scenarios import OPTIONAL_SCENARIOS, _failed_section

    if key not in OPTIONAL_SCENARIOS:
        raise exc
    why = RuntimeError(f"the worker process running it died ({type(exc).__name__}: {exc})")
    return _failed_section(key, fn, why)


def _new_pool(jobs: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
    )


def _collect(plan: _Scheduler, key: str, fut: Future, t0: float) -> bool:
    """Record a finished future's section; ``True`` when its worker process died (then the
    scenario is requeued to run alone, or, lost a second time, it is the one that kills its
    worker: "not available", or the error for a scenario that is not optional)."""
    try:
        sec, exports = fut.result()
    except BrokenProcessPool as exc:
        if key in plan.suspects:
            sec = _lost_worker_section(key, plan.fns[key], exc)
            sec.seconds = time.perf_counter() - t0
            plan.finish(key, sec, {})
        else:
            plan.suspects.add(key)
            plan.waiting = _queue_order([*plan.waiting, (key, plan.fns[key])])
        return True
    plan.finish(key, sec, exports)
    return False


def _startable(plan: _Scheduler, running: dict[Future, str], jobs: int) -> list:
    """The scenarios to submit now: up to the free workers; a suspect (its worker died while it
    ran beside others) only alone, so that a second loss names it."""
    if any(k in plan.suspects for k in running.values()):
        return []
    out: list = []
    for key, fn in plan.ready():
        if len(running) + len(out) >= jobs:
            break
        if key in COMPILED_KERNEL_SCENARIOS and not plan.kernels_cached(running, out):
            continue
        if key in plan.suspects:
            if not running and not out:
                out.append((key, fn))
            break
        out.append((key, fn))
    return out


def run_in_workers(
    chosen: Sequence[tuple[str, Callable]],
    jobs: int,
    *,
    seed: int,
    quick: bool,
    n_configurations: int,
    bar=None,
) -> list:
    """Run ``chosen`` ``[(key, scenario function), …]`` in ``jobs`` worker processes; return the
    sections in the order of ``chosen``.  ``bar``: a tqdm bar, advanced per finished scenario,
    its postfix the running ones.  The scenario functions must be picklable (module-level)."""
    plan = _Scheduler(chosen)
    running: dict[Future, str] = {}
    started: dict[str, float] = {}
    pool = _new_pool(jobs)
    try:
        while plan.waiting or running:
            for key, fn in _startable(plan, running, jobs):
                args = (key, fn, seed, quick, n_configurations, plan.store_for(key))
                running[pool.submit(_run_task, *args)] = key
                started.setdefault(key, time.perf_counter())
                plan.take(key)
            if not running:  # pragma: no cover - the needs are among the chosen scenarios
                raise RuntimeError(f"report scenarios {plan.waiting} can never start")
            if bar is not None:
                bar.set_postfix_str(", ".join(running.values()))
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                key = running.pop(fut)
                broken = _collect(plan, key, fut, started[key]) or broken
            if broken:  # the pool is unusable: every other running scenario was lost with it
                wait(list(running))
                for fut, key in list(running.items()):
                    _collect(plan, key, fut, started[key])
                running.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = _new_pool(jobs)
            if bar is not None:
                bar.n = len(plan.sections)
                bar.set_postfix_str(", ".join(running.values()), refresh=False)
                bar.refresh()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return [plan.sections[k] for k, _ in chosen]
