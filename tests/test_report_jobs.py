"""`manikin report --jobs N` (manikin.report.jobs): the scenarios in worker processes give the
serial run's report, byte for byte; a failing scenario in a worker is "not available" with the
reason, as in a serial run, and the command exits 1."""

from __future__ import annotations

import json
import os

import pytest

import manikin.report.scenarios as rep
from manikin.cli import main
from manikin.errors import InvalidInputError


def boom(ctx):
    """A scenario that fails (module-level, so that a worker process can import it)."""
    raise RuntimeError("analysis broke in a worker")


def dies(ctx):
    """A scenario whose worker process dies (no exception: the process ends)."""
    os._exit(3)


def test_quick_report_in_two_workers_is_the_serial_report(tmp_path):
    """The whole --quick report, serial and in 2 workers: identical verdicts.json (every
    number), the same sections in the same order, and the same figures' count."""
    serial = rep.run_report(tmp_path / "serial", quick=True, progress=False, jobs=1)
    par = rep.run_report(tmp_path / "par", quick=True, progress=False, jobs=2)
    a = (tmp_path / "serial" / "verdicts.json").read_bytes()
    b = (tmp_path / "par" / "verdicts.json").read_bytes()
    assert a == b
    doc = json.loads(a)
    assert len(doc["verdicts"]) >= 25
    assert [v["verdict"] for v in doc["verdicts"]].count("not available") == 0
    assert [s.key for s in par.sections] == [s.key for s in serial.sections]
    assert [len(s.figures) for s in par.sections] == [len(s.figures) for s in serial.sections]
    assert [s.paragraphs for s in par.sections] == [s.paragraphs for s in serial.sections]
    assert [[t.rows for t in s.tables] for s in par.sections] == [
        [t.rows for t in s.tables] for s in serial.sections
    ]


def test_linearised_waits_for_the_scenarios_it_reads(tmp_path):
    """linearised with its three inputs, in 2 workers: it gets their exports (7 cases, as
    serially), not an empty store (which would give fewer cases)."""
    only = ["certificate", "eq4", "internal_potential", "linearised"]
    kw = dict(quick=True, progress=False, scenarios=only, n_configurations=20)
    s = rep.run_report(None, jobs=1, **kw)
    p = rep.run_report(None, jobs=2, **kw)
    assert p.document == s.document

    def cases(r):
        return sum(len(v.details["cases"]) for v in r.verdicts if v.scenario == "linearised")

    assert cases(p) == cases(s) == 7


def test_failing_scenario_in_a_worker_is_not_available(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(rep, "SCENARIOS", [("audit", boom), ("eq4", rep.scenario_eq4)])
    code = main(["report", "--quick", "--no-progress", "--jobs", "2", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert code == 1
    assert "analysis broke in a worker" in out.out and "not available" in out.out
    doc = json.loads((tmp_path / "verdicts.json").read_text("utf-8"))
    audit = [v for v in doc["verdicts"] if v["scenario"] == "audit"]
    assert [v["verdict"] for v in audit] == ["not available"] * 3
    assert all("RuntimeError: analysis broke in a worker" in v["meaning"] for v in audit)
    assert [(s["key"], s["available"]) for s in doc["scenarios"]] == [
        ("audit", False),
        ("eq4", True),
    ]
    # the other scenario ran in the other worker and answered
    assert {v["verdict"] for v in doc["verdicts"] if v["scenario"] == "eq4"} == {
        "passive",
        "not passive",
    }


def test_a_worker_that_dies_makes_its_scenario_not_available(monkeypatch):
    monkeypatch.setattr(rep, "SCENARIOS", [("contacts", dies), ("eq4", rep.scenario_eq4)])
    r = rep.run_report(None, quick=True, progress=False, jobs=2)
    (c,) = [v for v in r.verdicts if v.scenario == "contacts"]
    assert c.verdict == "not available" and "worker process" in c.meaning
    # eq4 either finished before the pool broke or was run again in a new pool: it answered
    assert {v.verdict for v in r.verdicts if v.scenario == "eq4"} <= {"passive", "not passive"}


def test_jobs_must_be_a_positive_integer(tmp_path):
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InvalidInputError, match="jobs"):
            rep.run_report(tmp_path, quick=True, progress=False, jobs=bad, scenarios=["eq4"])
    assert not (tmp_path / "verdicts.json").exists()
    assert main(["report", "--quick", "--jobs", "0", "--out", str(tmp_path)]) == 2
