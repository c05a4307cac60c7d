"""Timings of the passivity analysis: the observer over 10⁶ samples, certificates per second.

* ``observer``: :func:`manikin.analysis.passivity.passivity_observer` on two ports (a 6-D and a 3-D
one)
  over N = 10⁶ samples, for the rectangle and the trapezoid rule (vectorised; no Python loop).
* ``certificate``: :func:`manikin.analysis.passivity.certify` on ``manikin_m50`` (nv = 38) with two
  position ports (right_palm, right_tool) over seeded random configurations, for PlainSum and the
  prioritised law (dynamic projector); reported as configurations per second, which includes the
  Jacobians, the power matrix, its symmetric eigen-decomposition and the verification of the
  worst eigenvector through the architecture's torque.
* ``power_certificate``: the eigen-decomposition alone on a precomputed 6×6 power matrix.

Each timed case runs the current code and the frozen pre-speed-round copy
(``benchmarks/_passivity_before.py``) alternately in the same process (``impl`` = ``after`` /
``before``), and reports the median of the per-repeat ratios before/after together with the
largest difference of the results (observer: every array; certify: the min eigenvalues, and
whether the worst configuration, its verified power and the counterexample are identical).

Run ``python benchmarks/passivity.py`` (table) or ``--json`` (one JSON document). Medians over
repeats; OPENBLAS_NUM_THREADS defaults to 1 (small matrices).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _passivity_before import certify_before, passivity_observer_before  # noqa: E402
from step import machine_info  # noqa: E402

from manikin.analysis.passivity import (
    certify,
    frame_jacobian_fn,
    passivity_observer,
    power_certificate,
)
from manikin.control.architectures import PlainSum, Prioritized, power_matrix
from manikin.model.loading import load_model


def _median_time(fn, repeats: int) -> tuple[float, float, float]:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.percentile(ts, 10)), float(np.percentile(ts, 90))


def _ab(fns: dict, repeats: int, cpu: dict | None = None) -> dict:
    """Time each callable of ``fns`` alternately, ``repeats`` rounds; per-impl lists of wall
    times (and of CPU times, ``time.process_time``, into ``cpu`` when given: on a shared
    machine they are less disturbed by the other processes than the wall times)."""
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t0)
            if cpu is not None:
                cpu.setdefault(k, []).append(time.process_time() - c0)
    return ts


def _rel_diff(a, b) -> float:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300)) if a.size else 0.0


def bench_observer(n: int, repeats: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    W = [rng.normal(size=(n, 6)), rng.normal(size=(n, 3))]
    V = [rng.normal(size=(n, 6)), rng.normal(size=(n, 3))]
    rows = []
    for rule in ("rectangle", "trapezoid"):
        out = {}

        def after(r=rule, out=out):
            out["after"] = passivity_observer(t, W, V, rule=r)

        def before(r=rule, out=out):
            out["before"] = passivity_observer_before(t, W, V, rule=r)

        after()  # compile / warm up outside the timing
        cpu: dict = {}
        ts = _ab({"after": after, "before": before}, repeats, cpu)
        a, b = out["after"], out["before"]
        diff = {
            k: _rel_diff(getattr(a, k), getattr(b, k))
            for k in ("power", "energy", "total", "port_min", "min_total", "tol", "error_estimate")
        }
        ratio = float(np.median(np.array(ts["before"]) / np.array(ts["after"])))
        for impl in ("before", "after"):
            x = np.array(ts[impl])
            rows.append(
                {
                    "case": "observer",
                    "impl": impl,
                    "rule": rule,
                    "samples": n,
                    "ports": "6+3",
                    "median_ms": 1e3 * float(np.median(x)),
                    "p10_ms": 1e3 * float(np.percentile(x, 10)),
                    "p90_ms": 1e3 * float(np.percentile(x, 90)),
                    "cpu_median_ms": 1e3 * float(np.median(cpu[impl])),
                    **(
                        {
                            "speedup_median_ratio": ratio,
                            "max_rel_diff": diff,
                            "same_verdict": a.passive == b.passive and a.i_min == b.i_min,
                        }
                        if impl == "after"
                        else {}
                    ),
                }
            )
    return rows


def bench_certificates(n_configs: int, repeats: int, seed: int = 0) -> list[dict]:
    model = load_model("manikin_m50")
    jac = [
        frame_jacobian_fn(model, "right_palm", slice(0, 3)),
        frame_jacobian_fn(model, "right_tool", slice(0, 3)),
    ]
    B_a = 0.1 * np.eye(model.nv)
    rows = []
    for arch in (PlainSum(), Prioritized(levels=[[0], [1]], damping=0.0)):
        res = {}

        def after(a=arch, res=res):
            res["after"] = certify(a, model, None, jac, B_a, n=n_configs, seed=seed)

        def before(a=arch, res=res):
            res["before"] = certify_before(a, model, None, jac, B_a, n=n_configs, seed=seed)

        ts = _ab({"after": after, "before": before}, repeats)
        a, b = res["after"], res["before"]
        ratio = float(np.median(np.array(ts["before"]) / np.array(ts["after"])))
        same = (
            a.worst_index == b.worst_index
            and a.n_negative == b.n_negative
            and a.verified == b.verified
            and a.verified_power == b.verified_power
            and all(
                np.array_equal(x, y) for x, y in zip(a.worst.eigvec, b.worst.eigvec, strict=True)
            )
            and np.array_equal(a.configurations, b.configurations)
        )
        for impl in ("before", "after"):
            x = np.array(ts[impl])
            med = float(np.median(x))
            rows.append(
                {
                    "case": "certify",
                    "impl": impl,
                    "arch": arch.name,
                    "nv": model.nv,
                    "configs": n_configs,
                    "median_s": med,
                    "configs_per_s": n_configs / med,
                    "configs_per_s_p10_p90": [
                        n_configs / float(np.percentile(x, 90)),
                        n_configs / float(np.percentile(x, 10)),
                    ],
                    "min_eig": float(np.min(res[impl].min_eigs)),
                    **(
                        {
                            "speedup_median_ratio": ratio,
                            "min_eigs_max_rel_diff": _rel_diff(a.min_eigs, b.min_eigs),
                            "min_eigs_bitwise": bool(np.array_equal(a.min_eigs, b.min_eigs)),
                            "same_worst_and_counterexample": bool(same),
                        }
                        if impl == "after"
                        else {}
                    ),
                }
            )
    q = model.random_configuration(seed)
    Js = [f(q) for f in jac]
    M = power_matrix(Prioritized(levels=[[0], [1]], damping=0.0), Js, B_a)
    k = 20000
    med, _, _ = _median_time(lambda: [power_certificate(M, [3, 3]) for _ in range(k)], repeats)
    rows.append({"case": "power_certificate", "size": M.shape[0], "median_us": 1e6 * med / k})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON document on stdout")
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--configs", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--observer-only", action="store_true", help="skip the certificate cases")
    args = ap.parse_args(argv)
    results = bench_observer(args.samples, args.repeats)
    if not args.observer_only:
        results += bench_certificates(args.configs, max(3, args.repeats // 2))
    doc = {
        "machine": machine_info(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "results": results,
    }
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
        return 0
    for r in results:
        if r["case"] == "observer":
            extra = ""
            if r["impl"] == "after":
                extra = (
                    f"  before/after {r['speedup_median_ratio']:.2f}x,"
                    f" max rel diff {max(r['max_rel_diff'].values()):.1e},"
                    f" same verdict {r['same_verdict']}"
                )
            print(
                f"observer {r['impl']:6s} {r['rule']:9s} {r['samples']:>8d} samples:"
                f" median {r['median_ms']:.1f} ms"
                f" (p10 {r['p10_ms']:.1f}, p90 {r['p90_ms']:.1f}; CPU {r['cpu_median_ms']:.1f} ms)"
                f"{extra}"
            )
        elif r["case"] == "certify":
            lo, hi = r["configs_per_s_p10_p90"]
            extra = ""
            if r["impl"] == "after":
                extra = (
                    f"  before/after {r['speedup_median_ratio']:.2f}x,"
                    f" min eigs rel diff {r['min_eigs_max_rel_diff']:.1e}"
                    f" (bitwise {r['min_eigs_bitwise']}),"
                    f" same worst/counterexample {r['same_worst_and_counterexample']}"
                )
            print(
                f"certify {r['impl']:6s} {r['arch']:11s} nv={r['nv']} {r['configs']} configs: "
                f"{r['configs_per_s']:.0f} configs/s (p90..p10 {lo:.0f}..{hi:.0f}),"
                f" min eig {r['min_eig']:.3g}{extra}"
            )
        else:
            print(f"power_certificate {r['size']}x{r['size']}: {r['median_us']:.1f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
