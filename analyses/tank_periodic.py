"""The periodic-target counterexample with an energy tank, run by the one control step
(:func:`manikin.simulate`) for many cycles (issue 14; docs/passivity.md §9).

Prioritised control (eq. 2) on the two springs of :func:`manikin.analysis.tanks.periodic_springs`
generates about 1 J per 0.1 s cycle; with the tank (:class:`TankedPrioritized`,
``PERIODIC_TANK``) the ports' supplied energy stays ≥ −T(0), and the augmented balance
(manikin + springs + tank) closes in its discrete form (:func:`tank_balance`).

    python analyses/tank_periodic.py --cycles 10000 --save run.npz   # ≈ 1e6 steps
    python analyses/tank_periodic.py --load run.npz                  # analyse a saved run

Prints (and writes with ``--json``) the figures: ``min_port_energy / T(0)`` (≥ −1 is the bound),
the discrete balance's relative residual, and the prioritised run's energy over
``--prio-cycles`` cycles for comparison.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from manikin.analysis.tanks import (
    PERIODIC,
    PERIODIC_TANK,
    periodic_run,
    periodic_springs,
    tank_balance,
)
from manikin.control.architectures import Prioritized
from manikin.control.tanks import TankedPrioritized
from manikin.sim.trajectory import Trajectory


def _figures(traj: Trajectory) -> dict:
    tb = tank_balance(traj, periodic_springs())
    T0 = float(traj.channels["tank_T"][0])
    out = {
        "steps": int(len(traj.t) - 1),
        "cycles": float((traj.t[-1] - traj.t[0]) / PERIODIC["period"]),
        "T0_J": T0,
        "min_port_energy_J": tb.port_min_margin - T0,
        "min_port_energy_over_T0": (tb.port_min_margin - T0) / T0,
        "port_bound_margin_relative": tb.port_min_margin / T0,
        "min_T_J": tb.min_T,
        "max_T_J": float(np.max(traj.channels["tank_T"])),
        "kept_fraction": tb.kept_fraction,
        "port_relative_residual": tb.port_relative_residual,
        "rectangle_rule_relative_residual": tb.relative_residual,
        "targets_work_J": tb.discrete_supplied,
        "euler_spring_J": tb.euler_spring,
        "discrete_residual_J": tb.discrete_residual,
        "discrete_relative_residual": tb.discrete_relative_residual,
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=float, default=10_000.0, help="periods of 0.1 s to run")
    ap.add_argument("--prio-cycles", type=float, default=100.0, help="prioritised comparison")
    ap.add_argument("--save", type=Path, help="save the tanked trajectory (.npz)")
    ap.add_argument("--load", type=Path, help="analyse a saved tanked trajectory instead")
    ap.add_argument("--json", type=Path, help="write the figures as JSON")
    ap.add_argument("--overwrite", action="store_true", help="allow replacing --save / --json")
    a = ap.parse_args(argv)
    res: dict = {}
    if a.load is not None:
        traj = Trajectory.load(a.load)
    else:
        t0 = time.perf_counter()
        traj = periodic_run(TankedPrioritized(damping=0.0, **PERIODIC_TANK), a.cycles)
        res["tank_wall_s"] = time.perf_counter() - t0
        if a.save is not None:
            traj.save(a.save, overwrite=a.overwrite)
    res["tanked"] = _figures(traj)
    if a.prio_cycles > 0:
        pr = periodic_run(Prioritized(damping=0.0), a.prio_cycles)
        E = float(np.sum(pr.port_power[:-1].sum(axis=1) * np.diff(pr.t)))
        res["prioritized"] = {"cycles": a.prio_cycles, "port_energy_J": E}
    text = json.dumps(res, indent=2)
    print(text)
    if a.json is not None:
        if a.json.exists() and not a.overwrite:
            raise SystemExit(f"{a.json} exists; pass --overwrite or choose another file.")
        a.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
