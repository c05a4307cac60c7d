"""Parameter sweeps of :mod:`manikin.experiments` on Dask (``dask.distributed``).

A **spec** (TOML) names an experiment of :data:`EXPERIMENTS` and the tasks to run::

    [sweep]
    name = "demo"
    experiment = "reach"          # a key of EXPERIMENTS
    seed = 0                      # seed of the random draws

    [fixed]                       # the same for every task
    dt = 1e-3

    [grid]                        # Cartesian product
    model = ["manikin_f05", "manikin_m95"]

    [random]                      # `draws` seeded draws per grid point
    draws = 5
    K = { uniform = [100.0, 600.0] }      # also loguniform, integers (low ≤ x < high), choice
    seed = { integers = [0, 1000000000] }

    [checks]                      # figure ≤ bound for every task with status "ok"
    max_penetration_m = 1e-3

Task parameters are ``fixed ∪ grid point ∪ draws``, the draws from
``numpy.random.default_rng([sweep.seed, point index, draw index])``; its identity
``task_id`` is the first 16 hex digits of the SHA-256 of the canonical JSON of
``{experiment, params}`` — the same parameters give the same id on any machine.

**Execution** (:func:`run_sweep`): ``scheduler=None`` starts a :class:`distributed.LocalCluster`
(``workers`` processes, one thread each, BLAS at one thread through the workers' environment),
an address uses an existing Dask scheduler, ``"synchronous"`` runs the tasks in this process
(tests, CI).  Each task runs in :func:`execute` on a worker, which imports the experiment by
name and builds its models and Pinocchio ``Data`` itself; an exception becomes a row with
``status="error"``, the error and its traceback (the row's parameters reproduce it).

**Persistence** (:class:`RowStore`): the client appends every finished task's row to
``journal.jsonl`` the moment its result arrives (a crash of the client loses nothing
finished), and every :data:`BATCH_ROWS` rows or :data:`BATCH_SECONDS` s writes the pending rows
as one Parquet part ``parts/batch-<task_id>-<n>.parquet`` (temporary name + fsync +
:func:`os.replace`: a part is whole or absent), then empties the journal; ``resume`` skips the
tasks found in the parts or the journal.  A worker killed mid-task: Dask re-runs its tasks on
another worker (each future yields one result, and rows are keyed by the task id, so each
task appears exactly once); a task that kills workers ``distributed.scheduler.allowed-failures``
times over is recorded as an error (``KilledWorker``), not dropped.  At the end the parts are
gathered into ``results.parquet``, ``summary.json`` (counts, figure distributions, check
violations with their seeds) and the plots ``figures.png`` and ``failures.png``.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import math
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from manikin.errors import InvalidInputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Experiments a spec can name: name → "module:function" (imported on the worker).
EXPERIMENTS: dict[str, str] = {
    "reach": "manikin.experiments.campaign:reach_task",
    "lean_on_table": "manikin.experiments.lean_on_table:result",
    "collisions": "manikin.experiments.collisions:result",
    "drill": "manikin.experiments.drill:result",
    "audit_peers": "manikin.experiments.audit_peers:result",
    "sleep": "manikin.experiments.sweep:sleep_task",
}
#: Files a sweep writes in its folder (the only ones ``overwrite`` removes).
OWN_FILES = (
    "sweep.json",
    "results.parquet",
    "summary.json",
    "figures.png",
    "failures.png",
    "journal.jsonl",
)
PARTS = "parts"
JOURNAL = "journal.jsonl"
#: A Parquet part is written every BATCH_ROWS rows or BATCH_SECONDS s (see :class:`RowStore`).
BATCH_ROWS = 64
BATCH_SECONDS = 10.0
DISTRIBUTIONS = ("uniform", "loguniform", "integers", "choice")
#: Columns of every row besides the parameters (``p.<name>``) and figures (``f.<name>``).
BASE_COLUMNS = (
    "task_id",
    "index",
    "experiment",
    "params_json",
    "figures_json",
    "status",
    "error",
    "traceback",
    "wall_s",
    "worker",
    "cpu_s",
)


class SweepSpecError(InvalidInputError):
    """A sweep spec that cannot be read or names unknown experiments / parameters."""


# -------------------------------------------------------------------------------------------
# spec and tasks
# -------------------------------------------------------------------------------------------
@dataclass
class SweepSpec:
    """A parsed spec (module docstring).  ``source``: the file it came from, if any."""

    name: str
    experiment: str
    seed: int = 0
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    draws: int = 1
    random: dict[str, dict[str, Any]] = field(default_factory=dict)
    checks: dict[str, float] = field(default_factory=dict)
    source: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON form (what ``sweep.json`` stores; ``source`` left out)."""
        return {
            "name": self.name,
            "experiment": self.experiment,
            "seed": self.seed,
            "fixed": self.fixed,
            "grid": self.grid,
            "draws": self.draws,
            "random": self.random,
            "checks": self.checks,
        }

    def digest(self) -> str:
        """SHA-256 (16 hex digits) of :meth:`to_dict` — a resumed sweep must match it."""
        return _digest(self.to_dict())


def campaigns_dir() -> Path:
    """Folder of the bundled campaign specs (package data ``manikin.experiments.campaigns``)."""
    from importlib.resources import files

    return Path(str(files("manikin.experiments") / "campaigns"))


def bundled_specs() -> list[str]:
    """Names of the bundled specs (``manikin sweep NAME`` finds them)."""
    return sorted(p.stem for p in campaigns_dir().glob("*.toml"))


def load_spec(path_or_name: str | os.PathLike) -> SweepSpec:
    """Read a spec from a TOML file, or a bundled one by name (:func:`bundled_specs`)."""
    p = Path(path_or_name)
    if not p.is_file():
        cand = campaigns_dir() / f"{path_or_name}.toml"
        if str(path_or_name) in bundled_specs() and cand.is_file():
            p = cand
        else:
            raise SweepSpecError(
                f"sweep spec {str(path_or_name)!r} is neither a file nor a bundled spec "
                f"(bundled: {bundled_specs()}); check the path."
            )
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepSpecError(f"{p}: not valid TOML ({exc}); fix the file.") from exc
    spec = spec_from_dict(doc, where=str(p))
    spec.source = str(p)
    return spec


def _table(doc: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    v = doc.get(key, {})
    if not isinstance(v, Mapping):
        raise SweepSpecError(f"{where}: [{key}] must be a table, got {type(v).__name__}.")
    return dict(v)


def spec_from_dict(doc: Mapping[str, Any], where: str = "spec") -> SweepSpec:
    """Validate a spec document (the TOML's tables) and return the :class:`SweepSpec`."""
    if not isinstance(doc, Mapping):
        raise SweepSpecError(f"{where}: a spec is a table of tables, got {type(doc).__name__}.")
    unknown = sorted(set(doc) - {"sweep", "fixed", "grid", "random", "checks"})
    if unknown:
        raise SweepSpecError(
            f"{where}: unknown table(s) {unknown}; a spec has [sweep], [fixed], [grid], "
            "[random] and [checks]."
        )
    head = _table(doc, "sweep", where)
    exp = head.get("experiment")
    if exp not in EXPERIMENTS:
        raise SweepSpecError(
            f"{where}: [sweep] experiment = {exp!r} is unknown; choose one of "
            f"{sorted(EXPERIMENTS)}."
        )
    name = head.get("name", exp)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise SweepSpecError(f"{where}: [sweep] name must be a plain non-empty string.")
    seed = head.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SweepSpecError(f"{where}: [sweep] seed must be an integer ≥ 0, got {seed!r}.")
    fixed = _table(doc, "fixed", where)
    grid = _table(doc, "grid", where)
    for k, vals in grid.items():
        if not isinstance(vals, list) or not vals:
            raise SweepSpecError(f"{where}: [grid] {k} must be a non-empty list, got {vals!r}.")
    rnd = _table(doc, "random", where)
    draws = rnd.pop("draws", 1)
    if not isinstance(draws, int) or isinstance(draws, bool) or draws < 1:
        raise SweepSpecError(f"{where}: [random] draws must be an integer ≥ 1, got {draws!r}.")
    for k, d in rnd.items():
        _check_distribution(k, d, where)
    clash = (set(fixed) & set(grid)) | (set(fixed) & set(rnd)) | (set(grid) & set(rnd))
    if clash:
        raise SweepSpecError(
            f"{where}: parameter(s) {sorted(clash)} given twice ([fixed], [grid], [random])."
        )
    checks = _table(doc, "checks", where)
    for k, v in checks.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise SweepSpecError(f"{where}: [checks] {k} must be a finite number, got {v!r}.")
    return SweepSpec(
        name=name,
        experiment=exp,
        seed=seed,
        fixed=fixed,
        grid={k: list(v) for k, v in grid.items()},
        draws=draws,
        random=rnd,
        checks={k: float(v) for k, v in checks.items()},
    )


def _check_distribution(name: str, d: Any, where: str) -> None:
    if not isinstance(d, Mapping) or len(d) != 1 or next(iter(d)) not in DISTRIBUTIONS:
        raise SweepSpecError(
            f"{where}: [random] {name} must be one of {{uniform = [lo, hi]}}, "
            f"{{loguniform = [lo, hi]}}, {{integers = [lo, hi]}}, {{choice = [...]}}; got {d!r}."
        )
    kind, arg = next(iter(d.items()))
    if not isinstance(arg, list) or not arg:
        raise SweepSpecError(f"{where}: [random] {name}: {kind} needs a list, got {arg!r}.")
    if kind == "choice":
        return
    ok = len(arg) == 2 and all(
        isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in arg
    )
    if not ok or not arg[0] < arg[1]:
        raise SweepSpecError(f"{where}: [random] {name}: {kind} needs [lo, hi] with lo < hi.")
    if kind == "loguniform" and arg[0] <= 0:
        raise SweepSpecError(f"{where}: [random] {name}: loguniform needs lo > 0.")
    if kind == "integers" and not all(isinstance(a, int) for a in arg):
        raise SweepSpecError(f"{where}: [random] {name}: integers needs integer bounds.")


def _draw(rng: np.random.Generator, d: Mapping[str, Any]) -> Any:
    kind, arg = next(iter(d.items()))
    if kind == "uniform":
        return float(rng.uniform(arg[0], arg[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(arg[0]), math.log(arg[1]))))
    if kind == "integers":
        return int(rng.integers(arg[0], arg[1]))
    return arg[int(rng.integers(0, len(arg)))]


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def _digest(obj: Any) -> str:
    return hashlib.sha256(_canonical(obj).encode()).hexdigest()[:16]


def task_id(experiment: str, params: Mapping[str, Any]) -> str:
    """Stable identity of a task: SHA-256 (16 hex digits) of its canonical JSON."""
    return _digest({"experiment": experiment, "params": dict(params)})


@dataclass(frozen=True)
class Task:
    """One task: its position in the spec's order, id, experiment name and parameters."""

    index: int
    task_id: str
    experiment: str
    params: dict[str, Any]


def expand(spec: SweepSpec, limit: int | None = None) -> list[Task]:
    """The spec's tasks in a fixed order: draw 0 of every grid point (row-major), then draw 1,
    …; ``limit``: only the first ``limit`` — a subset that covers the grid evenly and is the
    same on every run."""
    keys = list(spec.grid)
    points = list(itertools.product(*(spec.grid[k] for k in keys))) if keys else [()]
    tasks: list[Task] = []
    seen: set[str] = set()
    for j in range(spec.draws):
        for ip, point in enumerate(points):
            if limit is not None and len(tasks) >= limit:
                return tasks
            rng = np.random.default_rng([spec.seed, ip, j])
            params = dict(spec.fixed)
            params.update(zip(keys, point, strict=True))
            for k in sorted(spec.random):
                params[k] = _draw(rng, spec.random[k])
            tid = task_id(spec.experiment, params)
            if tid in seen:  # the same parameters twice: one task
                continue
            seen.add(tid)
            tasks.append(Task(len(tasks), tid, spec.experiment, params))
    return tasks


# -------------------------------------------------------------------------------------------
# what runs on a worker
# -------------------------------------------------------------------------------------------
def resolve(experiment: str) -> Callable[..., Mapping[str, Any]]:
    """The function of a registered experiment (imported here: on the worker)."""
    if experiment not in EXPERIMENTS:
        raise SweepSpecError(
            f"unknown experiment {experiment!r}; choose one of {sorted(EXPERIMENTS)}."
        )
    mod, fn = EXPERIMENTS[experiment].split(":")
    return getattr(importlib.import_module(mod), fn)


def sleep_task(
    *, seconds: float = 0.1, seed: int = 0, fail: bool = False, exit_process: bool = False
) -> dict[str, Any]:
    """A test experiment: sleeps ``seconds``, returns a seeded number; ``fail`` raises;
    ``exit_process`` ends the process that runs it (tests of killed Dask workers only)."""
    time.sleep(float(seconds))
    if exit_process:
        os._exit(3)
    if fail:
        raise RuntimeError(f"sleep_task asked to fail (seed {seed})")
    return {"value": float(np.random.default_rng(seed).uniform()), "pid": os.getpid()}


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local:{socket.gethostname()}:{os.getpid()}"


def execute(index: int, tid: str, experiment: str, params: dict[str, Any]) -> dict[str, Any]:
    """Run one task and return its row (never raises for the task's own errors)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    figures: dict[str, Any] = {}
    status, error, tb = "ok", "", ""
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = resolve(experiment)(**params)
        if not isinstance(out, Mapping):
            raise TypeError(f"experiment {experiment!r} returned {type(out).__name__}, not a dict")
        figures = dict(out)
        status = (
            str(figures.get("status", "ok")) if isinstance(figures.get("status"), str) else "ok"
        )
    except Exception as exc:  # the row records it; the sweep goes on
        status, error, tb = "error", f"{type(exc).__name__}: {exc}", traceback.format_exc()
    row = make_row(
        index,
        tid,
        experiment,
        params,
        figures,
        status,
        error,
        tb,
        time.perf_counter() - t0,
        _worker_name(),
    )
    # the CPU time of the thread that ran the task (not the worker's event loop, heartbeats or a
    # co-hosted scheduler): what the task itself cost, robust to a loaded host
    row["cpu_s"] = time.thread_time() - c0
    return row


def execute_chunk(items: list[tuple[int, str, str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """:func:`execute` for several ``(index, task_id, experiment, params)``, one after the
    other (one Dask task for a chunk of sweep tasks)."""
    return [execute(*it) for it in items]


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)  # "nan" / "inf": strict JSON has neither
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "tolist"):
        return _jsonable(v.tolist())
    return v


def _column(v: Any) -> Any:
    """A figure or parameter as a column value: numbers as float, strings as str, other
    values (lists, dicts) as JSON text, None as null."""
    if v is None:
        return None
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    return json.dumps(_jsonable(v), sort_keys=True)


def make_row(index, tid, experiment, params, figures, status, error, tb, wall, worker) -> dict:
    """The row of one task (see :data:`BASE_COLUMNS`; ``p.*`` parameters, ``f.*`` figures)."""
    row: dict[str, Any] = {
        "task_id": tid,
        "index": int(index),
        "experiment": experiment,
        "params_json": _canonical(_jsonable(params)),
        "figures_json": _canonical(_jsonable(figures)),
        "status": status,
        "error": error,
        "traceback": tb,
        "wall_s": float(wall),
        "worker": worker,
    }
    for k, v in params.items():
        row[f"p.{k}"] = _column(v)
    for k, v in figures.items():
        if k != "status":
            row[f"f.{k}"] = _column(v)
    return row


# -------------------------------------------------------------------------------------------
# the result store
# -------------------------------------------------------------------------------------------
def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _row_table(rows: list[dict[str, Any]]):
    import pyarrow as pa

    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(r))
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {float, int}:
            data[c] = pa.array(vals, type=pa.int64() if c == "index" else pa.float64())
        else:
            data[c] = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
    return pa.table(data)


def write_part(out: Path, row: dict[str, Any]) -> Path:
    """Persist one row as ``parts/<task_id>.parquet`` (atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = out / PARTS / f"{row['task_id']}.parquet"
    sink = pa.BufferOutputStream()
    pq.write_table(_row_table([row]), sink)
    _atomic_write_bytes(path, sink.getvalue().to_pybytes())
    return path


def write_batch(out: Path, rows: list[dict[str, Any]]) -> Path:
    """Persist rows as one Parquet part (atomically): ``parts/<task_id>.parquet`` for one row,
    ``parts/batch-<first task_id>-<n>.parquet`` for n > 1."""
    if len(rows) == 1:
        return write_part(out, rows[0])
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = out / PARTS / f"batch-{rows[0]['task_id']}-{len(rows)}.parquet"
    sink = pa.BufferOutputStream()
    pq.write_table(_row_table(rows), sink)
    _atomic_write_bytes(path, sink.getvalue().to_pybytes())
    return path


class RowStore:
    """Where the client persists rows, as each task completes.

    :meth:`add` appends the row as one JSON line to ``journal.jsonl`` and hands it to the
    operating system (a crash of the client loses no finished row: ``resume`` reads the
    journal); every ``batch`` rows or ``seconds`` s the pending rows become one Parquet part
    (written atomically and fsynced) and the journal is emptied.  One small append per task
    instead of one Parquet file and one fsync per task: on a loaded 2-core machine the
    per-task Parquet write and fsync, done by the process that also hosts the local cluster's
    scheduler, delayed the next tasks (benchmarks/RESULTS.md).  A row in both a part and the
    journal (a crash between the two) is read once.
    """

    def __init__(self, out: Path, batch: int = BATCH_ROWS, seconds: float = BATCH_SECONDS) -> None:
        if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
            raise InvalidInputError(f"batch must be an integer ≥ 1, got {batch!r}.")
        self.out = Path(out)
        self.batch = batch
        self.seconds = float(seconds)
        self.pending: list[dict[str, Any]] = []
        self._t = time.monotonic()
        left = _journal_rows(self.out)  # rows of a client that died before their batch
        if left:
            write_batch(self.out, left)
        self._f = open(self.out / JOURNAL, "ab")  # closed by close()
        self._f.truncate(0)

    def add(self, row: dict[str, Any]) -> None:
        """Persist one row (journal line now; Parquet with its batch)."""
        line = json.dumps(row, allow_nan=True, separators=(",", ":")) + "\n"
        self._f.write(line.encode())
        self._f.flush()
        self.pending.append(row)
        if len(self.pending) >= self.batch or time.monotonic() - self._t >= self.seconds:
            self.flush()

    def flush(self) -> None:
        """Write the pending rows as one Parquet part, then empty the journal."""
        if self.pending:
            write_batch(self.out, self.pending)
            self.pending = []
        self._f.truncate(0)
        self._t = time.monotonic()

    def close(self) -> None:
        """Flush and remove the (then empty) journal."""
        if self._f.closed:
            return
        self.flush()
        self._f.close()
        (self.out / JOURNAL).unlink(missing_ok=True)


def _journal_rows(out: Path) -> list[dict[str, Any]]:
    """The rows of ``journal.jsonl`` (a torn last line, from a crash mid-write, is skipped)."""
    p = Path(out) / JOURNAL
    rows = []
    if p.is_file():
        for line in p.read_bytes().splitlines():
            try:
                r = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue
            if isinstance(r, dict) and isinstance(r.get("task_id"), str):
                rows.append(r)
    return rows


def finished_ids(out: Path) -> set[str]:
    """Ids of the tasks with a persisted row (in a part file or in the journal)."""
    import pyarrow.parquet as pq

    d = Path(out) / PARTS
    ids: set[str] = set()
    if d.is_dir():
        for p in d.glob("*.parquet"):
            if p.name.startswith("batch-"):
                ids.update(pq.read_table(p, columns=["task_id"]).column(0).to_pylist())
            else:
                ids.add(p.stem)
    ids.update(r["task_id"] for r in _journal_rows(out))
    return ids


def read_rows(out: Path) -> list[dict[str, Any]]:
    """Every persisted row, once per task (part files, then the journal), by task index."""
    import pyarrow.parquet as pq

    rows, seen = [], set()
    d = Path(out) / PARTS
    found = [r for p in sorted(d.glob("*.parquet")) for r in pq.read_table(p).to_pylist()]
    for r in found + _journal_rows(out):
        if r["task_id"] not in seen:
            seen.add(r["task_id"])
            rows.append(r)
    rows.sort(key=lambda r: r["index"])
    return rows


def read_results(out: str | os.PathLike):
    """``results.parquet`` of a finished sweep as a :class:`pyarrow.Table`."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out) / "results.parquet")


def prepare_out(out: Path, spec: SweepSpec, resume: bool, overwrite: bool) -> None:
    """Create ``out`` or check it: a folder of another sweep, or a non-empty folder that is not
    a sweep's, is refused; ``overwrite`` removes this module's own files only."""
    marker = out / "sweep.json"
    meta = {"spec": spec.to_dict(), "digest": spec.digest()}
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out} is a file; give a folder.")
    if out.is_dir() and any(out.iterdir()):
        if not marker.is_file():
            raise InvalidInputError(
                f"{out} is not empty and holds no sweep (no sweep.json); choose another --out."
            )
        try:
            old = json.loads(marker.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InvalidInputError(
                f"{marker} is unreadable ({exc}); choose another --out."
            ) from exc
        if overwrite:
            for f in OWN_FILES:
                (out / f).unlink(missing_ok=True)
            if (out / PARTS).is_dir():
                shutil.rmtree(out / PARTS)
        elif resume:
            if old.get("digest") != meta["digest"]:
                raise InvalidInputError(
                    f"{out} holds the results of another spec ({old.get('spec', {}).get('name')!r},"
                    f" digest {old.get('digest')}); resume needs the same spec, or --overwrite."
                )
        else:
            raise InvalidInputError(
                f"{out} already holds a sweep; pass --resume to finish it or --overwrite to "
                "replace it."
            )
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    _atomic_write_bytes(marker, (json.dumps(meta, indent=2) + "\n").encode())


# -------------------------------------------------------------------------------------------
# running
# -------------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: folder, task counts, the rows and the summary."""

    out: Path
    n_tasks: int
    n_skipped: int
    n_run: int
    seconds: float
    summary: dict[str, Any]
    rows: list[dict[str, Any]] = field(repr=False, default_factory=list)


WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def local_cluster(workers: int):
    """A :class:`distributed.LocalCluster` of ``workers`` processes, one thread each, BLAS at
    one thread, no dashboard."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=int(workers),
        threads_per_worker=1,
        processes=True,
        env=dict(WORKER_ENV),
        dashboard_address=":0",  # any free port: never collides with a running cluster
        silence_logs=40,
    )


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", file=sys.stderr)


def run_sweep(
    spec: SweepSpec | str | os.PathLike,
    out: str | os.PathLike,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    client: Any = None,
    resume: bool = False,
    overwrite: bool = False,
    limit: int | None = None,
    progress: bool = False,
    plots: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    batch: int = BATCH_ROWS,
    chunk: int = 1,
) -> SweepResult:
    """Run (or finish, ``resume``) the spec's tasks into the folder ``out`` (module docstring).

    ``scheduler``: None → a :func:`local_cluster` of ``workers``; ``"synchronous"`` → in this
    process; else the address of a running Dask scheduler (``tcp://host:8786``).  ``client``:
    an existing :class:`distributed.Client` (overrides ``scheduler``).  ``on_row`` is called
    with each persisted row (the worker-kill test uses it).  ``batch``: rows per Parquet part
    (:class:`RowStore`; every row is in the journal as soon as it arrives).  ``chunk``: tasks
    per Dask task (:func:`execute_chunk`; > 1 saves a scheduler round trip per task, which on
    a loaded machine costs tens of ms; the rows of a chunk arrive together; a chunk that fails
    as a whole, e.g. its worker was killed too often, is re-run task by task).
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise InvalidInputError(f"workers must be an integer ≥ 1, got {workers!r}.")
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise InvalidInputError(f"chunk must be an integer ≥ 1, got {chunk!r}.")
    if limit is not None and (not isinstance(limit, int) or limit < 1):
        raise InvalidInputError(f"limit must be an integer ≥ 1, got {limit!r}.")
    out = Path(out)
    tasks = expand(spec, limit)
    prepare_out(out, spec, resume, overwrite)
    done = finished_ids(out) if resume else set()
    todo = [t for t in tasks if t.task_id not in done]
    t0 = time.perf_counter()
    bar = _progress(len(todo), progress, f"sweep {spec.name}")
    store = RowStore(out, batch)

    def persist(row: dict[str, Any]) -> None:
        store.add(row)
        if bar is not None:
            bar.update(1)
        if on_row is not None:
            on_row(row)

    try:
        if client is None and scheduler == "synchronous":
            for t in todo:
                persist(execute(t.index, t.task_id, t.experiment, t.params))
        else:
            _run_dask(todo, persist, scheduler, workers, client, chunk)
    finally:
        store.close()
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    wanted = {t.task_id for t in tasks}
    rows = [r for r in read_rows(out) if r["task_id"] in wanted]
    summary = summarize(spec, rows)
    summary.update(seconds=seconds, n_run=len(todo), n_skipped=len(tasks) - len(todo))
    write_results(out, rows, summary, plots=plots)
    return SweepResult(out, len(tasks), len(tasks) - len(todo), len(todo), seconds, summary, rows)


def _run_dask(
    todo: list[Task], persist, scheduler: str | None, workers: int, client, chunk: int = 1
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover
        raise InvalidInputError(
            "dask.distributed is not installed: pip install 'manikin[sweep]', or use "
            "--scheduler synchronous."
        ) from exc
    own_cluster = own_client = None
    try:
        if client is None:
            if scheduler is None:
                own_cluster = local_cluster(workers)
                own_client = client = Client(own_cluster)
            else:
                try:
                    own_client = client = Client(scheduler, timeout="10s")
                except (OSError, TimeoutError, ValueError) as exc:
                    raise InvalidInputError(
                        f"cannot reach a Dask scheduler at {scheduler!r} ({exc}); start one "
                        "(`dask scheduler`) or drop --scheduler for a local cluster."
                    ) from exc
        by_key: dict[str, list[Task]] = {}
        futures = []

        def submit(group: list[Task]):
            if len(group) == 1:
                t = group[0]
                f = client.submit(
                    execute,
                    t.index,
                    t.task_id,
                    t.experiment,
                    t.params,
                    key=f"task-{t.task_id}",
                    pure=False,
                )
            else:
                items = [(t.index, t.task_id, t.experiment, t.params) for t in group]
                key = f"tasks-{group[0].task_id}-{len(group)}"
                f = client.submit(execute_chunk, items, key=key, pure=False)
            by_key[f.key] = group
            return f

        for i in range(0, len(todo), chunk):
            futures.append(submit(todo[i : i + chunk]))
        pending = as_completed(futures)
        for fut in pending:
            group = by_key.pop(fut.key)
            try:
                out = fut.result()
                rows = out if isinstance(out, list) else [out]
            except Exception as exc:  # e.g. KilledWorker: recorded, never dropped
                if len(group) > 1:  # a chunk: its tasks again one by one, to find the culprit
                    for t in group:
                        pending.add(submit([t]))
                    fut.release()
                    continue
                t = group[0]
                rows = [
                    make_row(
                        t.index,
                        t.task_id,
                        t.experiment,
                        t.params,
                        {},
                        "error",
                        f"{type(exc).__name__}: {exc}",
                        traceback.format_exc(),
                        math.nan,
                        "",
                    )
                ]
            for row in rows:
                persist(row)
            fut.release()
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


# -------------------------------------------------------------------------------------------
# summary and plots
# -------------------------------------------------------------------------------------------
def _seed_of(row: Mapping[str, Any]) -> Any:
    return json.loads(row["params_json"]).get("seed")


def summarize(spec: SweepSpec, rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts by status, each numeric figure's min / median / max / 99th percentile, and the
    check violations: tasks with status ``ok`` whose figure exceeds its bound or is missing /
    not finite (listed with task id and seed), plus every ``error`` task."""
    rows = list(rows)
    status: dict[str, int] = {}
    for r in rows:
        status[r["status"]] = status.get(r["status"], 0) + 1
    figs = sorted({k for r in rows for k in r if k.startswith("f.")})
    dist = {}
    for k in figs:
        x = np.array([r[k] for r in rows if isinstance(r.get(k), float)], float)
        x = x[np.isfinite(x)]
        if x.size:
            dist[k[2:]] = {
                "n": int(x.size),
                "min": float(x.min()),
                "median": float(np.median(x)),
                "p99": float(np.percentile(x, 99)),
                "max": float(x.max()),
            }
    violations = []
    for r in rows:
        if r["status"] == "error":
            violations.append(
                {
                    "task_id": r["task_id"],
                    "seed": _seed_of(r),
                    "check": "error",
                    "value": r["error"],
                }
            )
            continue
        if r["status"] != "ok":
            continue
        for k, bound in spec.checks.items():
            v = r.get(f"f.{k}")
            if not (isinstance(v, float) and math.isfinite(v) and v <= bound):
                violations.append(
                    {
                        "task_id": r["task_id"],
                        "seed": _seed_of(r),
                        "check": k,
                        "value": v,
                        "bound": bound,
                    }
                )
    infeasible = [
        {"task_id": r["task_id"], "seed": _seed_of(r), "message": r.get("f.message") or ""}
        for r in rows
        if r["status"] == "infeasible"
    ]
    return {
        "name": spec.name,
        "experiment": spec.experiment,
        "n_rows": len(rows),
        "status": status,
        "figures": dist,
        "checks": spec.checks,
        "violations": violations,
        "infeasible": infeasible,
    }


def write_results(
    out: Path, rows: list[dict[str, Any]], summary: dict[str, Any], plots: bool = True
) -> None:
    """``results.parquet`` (all rows), ``summary.json`` and, with ``plots``, the figures."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(_row_table(rows) if rows else pa.table({}), sink)
    _atomic_write_bytes(out / "results.parquet", sink.getvalue().to_pybytes())
    doc = json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n"
    _atomic_write_bytes(out / "summary.json", doc.encode())
    if plots and rows:
        plot_figures(rows, out / "figures.png")
        plot_failures(rows, summary, out / "failures.png")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_figures(rows: list[dict[str, Any]], path: Path) -> None:
    """One histogram per numeric figure (log10 |x| when it spans > 3 decades)."""
    plt = _pyplot()
    figs = sorted({k for r in rows for k in r if k.startswith("f.")})
    series = []
    for k in figs:
        x = np.array([r[k] for r in rows if isinstance(r.get(k), float)], float)
        x = x[np.isfinite(x)]
        if x.size:
            series.append((k[2:], x))
    if not series:
        return
    n = len(series)
    nc = min(3, n)
    nr = math.ceil(n / nc)
    fig, axes = plt.subplots(nr, nc, figsize=(4.2 * nc, 2.8 * nr), squeeze=False)
    for ax, (name, x) in zip(axes.flat, series, strict=False):
        pos = np.abs(x[x != 0])
        if pos.size and pos.max() / max(pos.min(), 1e-300) > 1e3:
            ax.hist(np.log10(np.maximum(np.abs(x), 1e-300)), bins=40)
            ax.set_xlabel(f"log10 |{name}|")
        else:
            ax.hist(x, bins=40)
            ax.set_xlabel(name)
        ax.set_ylabel("tasks")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_failures(rows: list[dict[str, Any]], summary: dict[str, Any], path: Path) -> None:
    """For each parameter with few distinct values: tasks per value, split by outcome
    (ok, infeasible, check violated, error)."""
    plt = _pyplot()
    bad = {v["task_id"] for v in summary["violations"]}
    params = sorted({k for r in rows for k in r if k.startswith("p.")})
    params = [k for k in params if 1 < len({str(r.get(k)) for r in rows}) <= 12]
    if not params:
        params = ["status"]
    fig, axes = plt.subplots(1, len(params), figsize=(4.5 * len(params), 3.2), squeeze=False)
    for ax, k in zip(axes.flat, params, strict=True):
        vals = sorted({str(r.get(k)) for r in rows})
        cats = ("ok", "infeasible", "violation", "error")
        counts = {c: np.zeros(len(vals)) for c in cats}
        for r in rows:
            c = (
                "error"
                if r["status"] == "error"
                else "violation"
                if r["task_id"] in bad
                else ("infeasible" if r["status"] == "infeasible" else "ok")
            )
            counts[c][vals.index(str(r.get(k)))] += 1
        bottom = np.zeros(len(vals))
        for c, col in zip(cats, ("tab:green", "tab:orange", "tab:red", "black"), strict=True):
            ax.bar(range(len(vals)), counts[c], bottom=bottom, color=col, label=c)
            bottom += counts[c]
        ax.set_xticks(range(len(vals)), [v[:14] for v in vals], rotation=30, fontsize=7)
        ax.set_title(k[2:] if k.startswith("p.") else k, fontsize=9)
        ax.set_ylabel("tasks")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
