"""The sweep engine (manikin.experiments.sweep): spec expansion, task identity, persistence,
resume, errors recorded, folders refused, and a worker killed mid-sweep on a LocalCluster."""

from __future__ import annotations

import hashlib
import json
import os
import signal
from pathlib import Path

import pytest

from manikin.errors import ManikinError
from manikin.experiments import sweep as sw

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")


def _spec(**over) -> sw.SweepSpec:
    doc = {
        "sweep": {"name": "t", "experiment": "sleep", "seed": 3},
        "fixed": {"seconds": 0.0},
        "grid": {"fail": [False, True]},
        "random": {"draws": 3, "seed": {"integers": [0, 1000]}},
        "checks": {"value": 2.0},
    }
    for k, v in over.items():
        doc[k] = v
    return sw.spec_from_dict(doc)


def test_task_identity_is_the_hash_of_canonical_parameters():
    spec = _spec()
    tasks = sw.expand(spec)
    assert len(tasks) == 6
    t = tasks[0]
    canon = json.dumps(
        {"experiment": "sleep", "params": t.params}, sort_keys=True, separators=(",", ":")
    )
    assert t.task_id == hashlib.sha256(canon.encode()).hexdigest()[:16]
    # same spec → same tasks; another spec seed → other draws
    assert [x.task_id for x in sw.expand(_spec())] == [x.task_id for x in tasks]
    other = _spec(sweep={"name": "t", "experiment": "sleep", "seed": 4})
    assert {x.task_id for x in sw.expand(other)} != {x.task_id for x in tasks}
    # order: draw 0 of every grid point first, so a --limit covers the grid
    assert [x.params["fail"] for x in sw.expand(spec, limit=2)] == [False, True]


@pytest.mark.parametrize(
    "doc_patch, words",
    [
        ({"sweep": {"experiment": "nope"}}, "unknown"),
        ({"grid": {"fail": []}}, "non-empty list"),
        ({"random": {"K": {"uniform": [2.0, 1.0]}}}, "lo < hi"),
        ({"random": {"K": {"gauss": [0, 1]}}}, "must be one of"),
        ({"fixed": {"fail": True}}, "given twice"),
        ({"checks": {"value": "big"}}, "finite number"),
        ({"extra": {}}, "unknown table"),
    ],
)
def test_bad_specs_are_refused_with_a_message(doc_patch, words):
    doc = {
        "sweep": {"name": "t", "experiment": "sleep"},
        "grid": {"fail": [False]},
    }
    for k, v in doc_patch.items():
        doc[k] = {**doc.get(k, {}), **v}
    with pytest.raises(sw.SweepSpecError, match=words):
        sw.spec_from_dict(doc)


def test_synchronous_sweep_records_errors_with_seed_and_resume_skips_done(tmp_path):
    out = tmp_path / "s"
    spec = _spec()
    res = sw.run_sweep(spec, out, scheduler="synchronous", plots=False, batch=1)
    rows = res.rows
    assert len(rows) == 6 and len({r["task_id"] for r in rows}) == 6
    errors = [r for r in rows if r["status"] == "error"]
    assert len(errors) == 3 and all("asked to fail" in r["error"] for r in errors)
    for r in errors:  # the error names the seed that reproduces it, and the row has it too
        seed = json.loads(r["params_json"])["seed"]
        assert f"seed {seed}" in r["error"] and r["p.seed"] == seed
    assert {v["task_id"] for v in res.summary["violations"]} == {r["task_id"] for r in errors}
    # the results table holds exactly the rows
    tab = sw.read_results(out)
    assert sorted(tab.column("task_id").to_pylist()) == sorted(r["task_id"] for r in rows)
    # one part per row with batch=1: remove two parts, resume re-runs exactly those two
    gone = sorted(os.listdir(out / "parts"))[:2]
    for g in gone:
        (out / "parts" / g).unlink()
    seen = []
    res2 = sw.run_sweep(
        spec,
        out,
        scheduler="synchronous",
        resume=True,
        plots=False,
        on_row=lambda r: seen.append(r["task_id"]),
    )
    assert sorted(seen) == sorted(Path(g).stem for g in gone)
    assert res2.n_skipped == 4 and len(res2.rows) == 6
    # the ok rows are bit-identical to the first run's (same seed, same figures)
    first = {r["task_id"]: r["figures_json"] for r in rows if r["status"] == "ok"}
    again = {r["task_id"]: r["figures_json"] for r in res2.rows if r["status"] == "ok"}
    assert first == again


def test_folders_are_refused_and_user_files_never_touched(tmp_path):
    spec = _spec()
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    with pytest.raises(ManikinError, match="holds no sweep"):
        sw.run_sweep(spec, user, scheduler="synchronous", plots=False, overwrite=True)
    assert os.listdir(user) == ["notes.txt"]
    out = tmp_path / "s"
    sw.run_sweep(spec, out, scheduler="synchronous", plots=False)
    (out / "notes.txt").write_text("keep")
    with pytest.raises(ManikinError, match="--resume"):
        sw.run_sweep(spec, out, scheduler="synchronous", plots=False)
    other = _spec(sweep={"name": "t", "experiment": "sleep", "seed": 9})
    with pytest.raises(ManikinError, match="another spec"):
        sw.run_sweep(other, out, scheduler="synchronous", plots=False, resume=True)
    sw.run_sweep(other, out, scheduler="synchronous", plots=False, overwrite=True)
    assert (out / "notes.txt").read_text() == "keep"
    assert len(sw.read_rows(out)) == 6


def test_cli_sweep_synchronous(tmp_path, capsys):
    from manikin.cli import main

    spec = tmp_path / "s.toml"
    spec.write_text(
        '[sweep]\nname = "c"\nexperiment = "sleep"\n[fixed]\nseconds = 0.0\n'
        "[random]\ndraws = 4\nseed = { integers = [0, 100] }\n"
    )
    out = tmp_path / "o"
    rc = main(
        ["sweep", str(spec), "--out", str(out), "--scheduler", "synchronous", "--no-progress"]
    )
    assert rc == 0
    assert "4 tasks" in capsys.readouterr().out
    assert (out / "figures.png").stat().st_size > 0 and (out / "failures.png").is_file()
    rc = main(["sweep", str(spec), "--out", str(out), "--scheduler", "synchronous"])
    assert rc == 2 and "--resume" in capsys.readouterr().err
    rc = main(["sweep", str(tmp_path / "missing.toml")])
    assert rc == 2 and "neither a file" in capsys.readouterr().err


def test_worker_killed_mid_task_every_task_exactly_once(tmp_path):
    """LocalCluster of 2 worker processes; after 3 rows, SIGKILL one worker while it runs a
    task: its tasks re-run elsewhere and the table has each task exactly once, all ok."""
    from distributed import Client

    spec = sw.spec_from_dict(
        {
            "sweep": {"name": "kill", "experiment": "sleep", "seed": 1},
            "fixed": {"seconds": 0.4},
            "random": {"draws": 16, "seed": {"integers": [0, 10**9]}},
        }
    )
    cluster = sw.local_cluster(2)
    client = Client(cluster)
    killed: list[int] = []
    rows_seen: list[str] = []
    # the workers' BLAS runs one thread (their environment)
    env = client.run(lambda: os.environ.get("OPENBLAS_NUM_THREADS"))
    assert set(env.values()) == {"1"} and len(env) == 2

    def on_row(row):
        rows_seen.append(row["task_id"])
        if not killed and len(rows_seen) >= 3:
            busy = [w for w, tasks in client.processing().items() if tasks]
            if not busy:
                return
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    try:
        res = sw.run_sweep(spec, tmp_path / "k", client=client, plots=False, on_row=on_row)
    finally:
        client.close()
        cluster.close()
    assert killed, "no worker was busy: the test did not kill anything"
    ids = [r["task_id"] for r in res.rows]
    assert len(ids) == 16 and len(set(ids)) == 16
    assert sorted(ids) == sorted(t.task_id for t in sw.expand(spec))
    assert all(r["status"] == "ok" for r in res.rows), [r["error"] for r in res.rows]
    # the killed process finished no task after the kill; survivors did the rest
    pids = {json.loads(r["figures_json"])["pid"] for r in res.rows}
    assert len(pids) >= 2
    # the rows are in Parquet parts (batches), the journal is gone
    assert len(sw.read_rows(tmp_path / "k")) == 16
    assert not (tmp_path / "k" / sw.JOURNAL).exists()


def test_a_task_that_raises_on_a_dask_worker_is_recorded(tmp_path):
    res = sw.run_sweep(_spec(), tmp_path / "d", workers=2, plots=False)
    assert sorted(r["status"] for r in res.rows) == ["error"] * 3 + ["ok"] * 3
    assert all(r["worker"].startswith("tcp://") for r in res.rows)


def test_parts_are_written_atomically(tmp_path):
    (tmp_path / "parts").mkdir()
    row = sw.make_row(0, "abc", "sleep", {"seed": 1}, {"value": 0.5}, "ok", "", "", 0.1, "w")
    p = sw.write_part(tmp_path, row)
    assert p.name == "abc.parquet" and sw.read_rows(tmp_path)[0]["f.value"] == 0.5
    assert [f.name for f in (tmp_path / "parts").iterdir()] == ["abc.parquet"]  # no temp left


def test_a_client_killed_mid_sweep_loses_no_row(tmp_path):
    """Rows reach the journal as they arrive: a client that dies (no close, no batch written,
    a torn last line) loses none; resume runs exactly the missing tasks, each row once."""
    spec = _spec(grid={"fail": [False]}, random={"draws": 8, "seed": {"integers": [0, 10**6]}})
    tasks = sw.expand(spec)
    out = tmp_path / "c"
    sw.prepare_out(out, spec, resume=False, overwrite=False)
    store = sw.RowStore(out, batch=100)
    first = [sw.execute(t.index, t.task_id, t.experiment, t.params) for t in tasks[:5]]
    for r in first:
        store.add(r)
    store._f.write(b'{"task_id": "torn')  # killed mid-write; the store is never closed
    store._f.flush()
    assert not list((out / "parts").iterdir())  # nothing in Parquet yet
    assert sw.finished_ids(out) == {t.task_id for t in tasks[:5]}
    seen = []
    res = sw.run_sweep(
        spec,
        out,
        scheduler="synchronous",
        resume=True,
        plots=False,
        on_row=lambda r: seen.append(r["task_id"]),
    )
    assert sorted(seen) == sorted(t.task_id for t in tasks[5:])
    ids = [r["task_id"] for r in res.rows]
    assert sorted(ids) == sorted(t.task_id for t in tasks) and len(set(ids)) == 8
    again = {r["task_id"]: r["figures_json"] for r in res.rows}
    assert all(again[r["task_id"]] == r["figures_json"] for r in first)
    assert not (out / sw.JOURNAL).exists()
    assert sw.read_results(out).num_rows == 8


def test_rows_are_batched_into_few_parquet_parts(tmp_path):
    spec = _spec(grid={"fail": [False]}, random={"draws": 10, "seed": {"integers": [0, 10**6]}})
    res = sw.run_sweep(spec, tmp_path / "b", scheduler="synchronous", plots=False, batch=4)
    parts = sorted(p.name for p in (tmp_path / "b" / "parts").iterdir())
    assert len(parts) == 3 and all(p.startswith("batch-") or len(p) == 24 for p in parts)
    assert len(sw.read_rows(tmp_path / "b")) == 10 == len(res.rows)
    assert sw.finished_ids(tmp_path / "b") == {r["task_id"] for r in res.rows}
    with pytest.raises(ManikinError, match="batch"):
        sw.RowStore(tmp_path / "b", batch=0)


def test_chunks_on_dask_a_killed_chunk_is_rerun_task_by_task(tmp_path):
    """chunk=2 on 2 workers, allowed-failures 0 (a task on a killed worker fails at once):
    SIGKILL a busy worker after the first rows; its chunk fails with KilledWorker and is
    re-run task by task on the survivor, so every task ends once and ok, none as an error."""
    import dask
    from distributed import Client

    spec = sw.spec_from_dict(
        {
            "sweep": {"name": "chunk", "experiment": "sleep", "seed": 2},
            "fixed": {"seconds": 0.3},
            "random": {"draws": 12, "seed": {"integers": [0, 10**9]}},
        }
    )
    killed: list[int] = []
    seen: list[str] = []
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = sw.local_cluster(2)
        client = Client(cluster)

        def on_row(row):
            seen.append(row["task_id"])
            if not killed and len(seen) >= 2:
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                    killed.append(pid)
                    os.kill(pid, signal.SIGKILL)

        try:
            res = sw.run_sweep(
                spec, tmp_path / "c", client=client, plots=False, chunk=2, on_row=on_row
            )
        finally:
            client.close()
            cluster.close()
    assert killed, "no worker was busy: the test did not kill anything"
    ids = [r["task_id"] for r in res.rows]
    assert sorted(ids) == sorted(t.task_id for t in sw.expand(spec)) and len(set(ids)) == 12
    assert all(r["status"] == "ok" for r in res.rows), [r["error"] for r in res.rows]
    with pytest.raises(ManikinError, match="chunk"):
        sw.run_sweep(spec, tmp_path / "d", scheduler="synchronous", chunk=0)
