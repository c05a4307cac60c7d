"""Bit-identical reruns (issue 15): a task's row depends only on its parameters and seed.

The cause found: proxsuite 0.8 returns, for the same dual QP (same W, c, settings), answers
that differ in the last digits from one fresh QP object to the next (its result depends on the
heap state, not only on the inputs); a contact-rich run carried that ~1e-13 into its figures.
VelocityQP now re-solves exactly on the active set proxsuite found (a LAPACK Cholesky of
W_AA), so the same inputs give the same bits.  Both tests failed before that change."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from manikin.constraints.qp import VelocityQP
from manikin.experiments import sweep as sw


def test_velocity_qp_answer_depends_only_on_its_inputs():
    """The same random LCP-QP solved by 25 fresh VelocityQP objects, with the heap perturbed
    between them: one answer, bit for bit (before the fix: 18 of 20 problems gave two)."""
    rng = np.random.default_rng(3)
    for _ in range(8):
        nv, m = 38, 11
        A = rng.normal(size=(nv, nv))
        B = A @ A.T + nv * np.eye(nv)
        J = rng.normal(size=(m, nv))
        vf, b = rng.normal(size=nv), rng.normal(size=m)
        answers, junk = set(), []
        for _ in range(25):
            junk.append(np.empty(int(rng.integers(1, 300))))  # shift later allocations
            s = VelocityQP(nv).solve(B, vf, J, b)
            assert s.status == "optimal"
            answers.add(s.x.tobytes() + s.z.tobytes())
        assert len(answers) == 1
        # and it is the LCP's answer: complementarity and feasibility to 1e-9
        slack = J @ s.x - b
        assert slack.min() >= -1e-9 and np.abs(np.minimum(s.z, slack)).max() <= 1e-9


def test_task_rerun_after_other_tasks_gives_identical_bytes():
    """One campaign task (a contact-rich one whose energy residual used to change in its 16th
    digit between reruns) run first, then after other tasks of other cells in the same
    process, three times: the same row figures, byte for byte."""
    tasks = sw.expand(sw.load_spec("reliability_ci"), 200)
    key = next(t for t in tasks if t.params["seed"] == 277816692)  # trap, manikin_m95, plain
    others = [tasks[1], tasks[2], tasks[12]]  # table/wall cells, virtual mechanism among them
    assert {t.params["architecture"] for t in others} == {"plain", "virtual_mechanism"}

    def figures(t):
        row = sw.execute(t.index, t.task_id, t.experiment, t.params)
        assert row["status"] == "ok", row["error"]
        return row["figures_json"]

    first = figures(key)
    for t in others:
        figures(t)
    again = [figures(key) for _ in range(3)]
    assert all(a == first for a in again), [json.loads(a) for a in again if a != first][:1]


_ORDER_SCRIPT = """
import json, sys
from manikin.experiments import sweep as sw
tasks = sw.expand(sw.load_spec("reliability"), 69)
for i in map(int, sys.argv[1:]):
    t = tasks[i]
    row = sw.execute(t.index, t.task_id, t.experiment, t.params)
print(row["figures_json"])
"""


@pytest.mark.xfail(
    strict=True,
    reason="known, cause not found (docs/campaign.md, 'Reruns'): campaign task 68 (trap, "
    "manikin_m95, plain; no proxsuite QP in it) gives other last digits in a fresh process "
    "after task 0 (table, manikin_f05) than after no task or after others",
)
def test_campaign_task_does_not_depend_on_the_first_task_of_its_process():
    import subprocess
    import sys

    def run(*idx):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        cmd = [sys.executable, "-c", _ORDER_SCRIPT, *map(str, idx)]
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        return out.stdout.strip().splitlines()[-1]

    assert run(68) == run(0, 68)
