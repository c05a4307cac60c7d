"""The reliability campaign's CI subset (200 tasks of campaigns/reliability_ci.toml, synchronous
scheduler): every guarantee holds or the task is listed with its seed; infeasible runs name
their conflicting constraints; nothing is lost as a crash or a NaN; a rerun with the task's
parameters reproduces the row bit for bit (tests/test_rerun_bits.py: the cause of the earlier
last-digit differences)."""

from __future__ import annotations

import json
import math

import pytest

from manikin.experiments import sweep as sw

pytest.importorskip("pyarrow")

N_CI = 200


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    return sw.run_sweep("reliability_ci", out, scheduler="synchronous", limit=N_CI, plots=True)


def test_campaign_subset_meets_every_bound(campaign):
    res = campaign
    rows = res.rows
    assert len(rows) == N_CI and len({r["task_id"] for r in rows}) == N_CI
    spec = sw.load_spec("reliability_ci")
    assert set(spec.checks) == {
        "max_penetration_m",
        "max_joint_limit_violation_rad",
        "max_complementarity",
        "energy_balance_relative_residual",
    }
    assert spec.checks["max_penetration_m"] == 1e-3
    assert spec.checks["max_complementarity"] == 1e-7
    # the grid is covered: every scenario x model x architecture appears
    cells = {(r["p.scenario"], r["p.model"], r["p.architecture"]) for r in rows}
    assert len(cells) == 24
    errors = [(r["task_id"], r["p.seed"], r["error"]) for r in rows if r["status"] == "error"]
    assert not errors, errors
    assert {r["status"] for r in rows} <= {"ok", "infeasible"}
    # independent re-check of the summary's verdicts from the raw figures: every ok task over a
    # bound (or without a finite figure) is listed, with its seed, and no other
    expect = set()
    for r in rows:
        if r["status"] != "ok":
            continue
        for k, bound in spec.checks.items():
            v = r[f"f.{k}"]
            if not (isinstance(v, float) and math.isfinite(v) and v <= bound):
                expect.add((r["task_id"], r["p.seed"], k))
    listed = {(v["task_id"], v["seed"], v["check"]) for v in res.summary["violations"]}
    assert listed == expect
    # a listed violation is reproduced by its seed (the same value again)
    if res.summary["violations"]:
        v = res.summary["violations"][0]
        r = next(x for x in rows if x["task_id"] == v["task_id"])
        again = sw.execute(r["index"], r["task_id"], r["experiment"], json.loads(r["params_json"]))
        assert again[f"f.{v['check']}"] == v["value"]
    # the 0.1 s CI runs are faster than the campaign's and some exceed a bound (joint limits,
    # penetration, energy: docs/campaign.md); they are listed above, never dropped.  The
    # complementarity of the solved QPs holds everywhere:
    assert not [v for v in res.summary["violations"] if v["check"] == "max_complementarity"]


def test_infeasible_tasks_name_their_constraints(campaign):
    for r in campaign.rows:
        if r["status"] == "infeasible":
            msg = r["f.message"] or ""
            assert "contact:" in msg or "joint" in msg or "limit" in msg, msg
    listed = {x["task_id"] for x in campaign.summary["infeasible"]}
    assert listed == {r["task_id"] for r in campaign.rows if r["status"] == "infeasible"}


def test_rerun_with_seed_reproduces_the_row(campaign):
    """Rerun a few tasks from their parameters (after the whole subset ran in this process):
    the same status and the same figures, byte for byte."""
    rows = campaign.rows
    pick = [rows[0], rows[7], rows[68], rows[-1]]
    pick += [r for r in rows if r["status"] == "infeasible"][:1]
    for r in pick:
        params = json.loads(r["params_json"])
        again = sw.execute(r["index"], r["task_id"], r["experiment"], params)
        assert again["status"] == r["status"]
        assert again["figures_json"] == r["figures_json"], r["task_id"]


def test_campaign_writes_table_summary_and_plots(campaign):
    out = campaign.out
    tab = sw.read_results(out)
    assert tab.num_rows == N_CI
    assert {"task_id", "status", "wall_s", "worker", "p.seed", "f.max_penetration_m"} <= set(
        tab.column_names
    )
    summ = json.loads((out / "summary.json").read_text())
    assert summ["n_rows"] == N_CI and sum(summ["status"].values()) == N_CI
    assert (out / "figures.png").stat().st_size > 1000
    assert (out / "failures.png").stat().st_size > 1000
