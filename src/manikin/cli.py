"""The ``manikin`` command line.

Structure: :func:`main` builds an :mod:`argparse` parser with one sub-parser per subcommand.
Each subcommand is a pair of small functions, ``add_<name>(subparsers)`` that declares the
arguments and sets ``func=cmd_<name>``, and ``cmd_<name>(args) -> int`` that does the work and
returns the exit code.  To add a subcommand, write the pair (here or in its own module) and
append the ``add_`` function to :data:`SUBCOMMANDS`.

Exit codes: 0 success, 1 a check found problems, 2 bad input (any :class:`ManikinError`: the
message goes to stderr, without a traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Callable
from typing import Any

from manikin._json import json_safe
from manikin.errors import ManikinError

# -- helpers -----------------------------------------------------------------------------------


def _fmt_range(r: list[float | None]) -> str:
    lo, hi = r
    f = lambda x: "  -inf" if x is None else f"{x:+.2f}"  # noqa: E731
    return f"[{f(lo)}, {f(hi)}]"


# -- models --------------------------------------------------------------------------------------


#: check_model's message for a neutral configuration outside the joint limits.  Not a problem:
#: :meth:`manikin.Model.neutral` clips it into the limits (reported as a note).
_NEUTRAL_OUTSIDE = "neutral configuration outside the limits"


def _model_record(name: str, m: Any) -> dict[str, Any]:
    """The one check of a loaded model behind ``manikin models`` and ``manikin models NAME...``.

    Returns the model's summary plus ``kind``, ``bundled``, ``status`` ("OK" / "problem"),
    ``problems`` (what makes the model unfit: missing expected frames, invalid inertias,
    inverted limits; for a manikin fewer than 30 joint DOF or missing head-trunk joints; for a
    bundled model, self-collision at the neutral configuration) and ``notes`` (reported, not
    problems: ``pin.neutral`` outside the limits, which ``Model.neutral()`` clips; self-contact
    at neutral in a model manikin does not ship; self-collision not checked without geometry).
    """
    from manikin.model.loading import (
        BUNDLED_MODELS,
        ERD_MODELS,
        EXPECTED_FRAMES,
        MANIKIN_PERCENTILES,
        check_model,
    )

    bundled = name in BUNDLED_MODELS
    kind = "manikin" if name in MANIKIN_PERCENTILES else "robot"
    problems: list[str] = []
    notes: list[str] = []
    for msg in check_model(m, EXPECTED_FRAMES[kind] if bundled else ()):
        if msg.startswith(_NEUTRAL_OUTSIDE):
            notes.append(f"{msg} (Model.neutral() clips it into the limits)")
        elif "self-collision" in msg and not bundled:
            notes.append(f"{msg} (in the model's own files; start from another configuration)")
        else:
            problems.append(msg)
    s = m.summary()
    if bundled and kind == "manikin":
        if s["nv_joints"] < 30:
            problems.append(f"only {s['nv_joints']} joint DOF besides the base (need >= 30)")
        missing = [
            j for j in ("head_alpha", "head_beta", "head_theta") if j not in s["head_joints"]
        ]
        if missing:
            problems.append(f"missing head-trunk joints {missing}")
    if s.get("n_collision_geometries") is None:
        notes.append("self-collision not checked (geometry not loaded)")
    rec: dict[str, Any] = {"name": name, "kind": kind, "bundled": bundled}
    rec.update(s)  # "name": the model's own (for a file path, not the path)
    if name in ERD_MODELS:
        rec["source_package"] = "example-robot-data"
    rec.update(status="problem" if problems else "OK", problems=problems, notes=notes)
    return rec


def _check_bundled_models() -> list[dict[str, Any]]:
    """Load and check every bundled model: one record with ``status`` OK / problem each."""
    from manikin.model.loading import BUNDLED_MODELS, MANIKIN_PERCENTILES, load_model

    out = []
    for name in BUNDLED_MODELS:
        kind = "manikin" if name in MANIKIN_PERCENTILES else "robot"
        try:
            m = load_model(name)
        except ManikinError as exc:
            out.append(
                {
                    "name": name,
                    "kind": kind,
                    "bundled": True,
                    "status": "problem",
                    "problems": [str(exc)],
                }
            )
            continue
        out.append(_model_record(name, m))
    return out


def _check_scenes() -> list[dict[str, Any]] | None:
    """Load every bundled scene; ``None`` when :mod:`manikin.scene.description` is not available."""
    try:
        from manikin.scene.description import list_scenes, load_scene
    except ImportError:
        return None
    out = []
    for name in list_scenes():
        rec: dict[str, Any] = {"name": name}
        try:
            sc = load_scene(name)
        except ManikinError as exc:
            rec.update(status="problem", problems=[str(exc)])
        else:
            obstacles = list(getattr(sc, "obstacles", []))
            rec.update(
                status="OK",
                problems=[],
                n_obstacles=len(obstacles),
                n_movables=len(getattr(sc, "movables", [])),
                markers=sorted(getattr(sc, "markers", {})),
            )
            if not obstacles:
                rec.update(status="problem", problems=["no obstacles"])
        out.append(rec)
    return out


def _erd_summaries() -> list[dict[str, Any]]:
    """Kinematic summaries of the example-robot-data models (geometry not loaded: fast)."""
    from manikin.model.loading import ERD_MODELS, list_models, load_model

    out = []
    for name in list_models(include_erd=True):
        if name not in ERD_MODELS:
            continue
        try:  # the same check as `manikin models NAME` (self-collision needs the geometry)
            s = _model_record(name, load_model(name, geometry=False))
        except ManikinError as exc:
            s = {"name": name, "status": "problem", "problems": [str(exc)]}
            warnings.warn(f"{name}: {exc}", stacklevel=1)
        out.append(s)
    return out


def add_models(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "models",
        help="list and check the bundled models, scenes and example-robot-data models",
        description="Load and check every bundled model and scene (one OK / problem line each), "
        "then list every model with nq, nv, frames of interest and joint ranges.",
    )
    p.add_argument(
        "names",
        nargs="*",
        metavar="NAME_OR_PATH",
        help="only these models (bundled or example-robot-data names, or URDF / MJCF paths)",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.add_argument("--no-erd", action="store_true", help="skip the example-robot-data models")
    p.add_argument("--ranges", action="store_true", help="print every joint range (table mode)")
    p.set_defaults(func=cmd_models)


def cmd_models(args: argparse.Namespace) -> int:
    """``manikin models``: exit 0 when every bundled model and scene checks OK, else 1."""
    if args.names:
        return _cmd_named_models(args)
    bundled = _check_bundled_models()
    scenes = _check_scenes()
    erd = [] if args.no_erd else _erd_summaries()
    ok = all(r["status"] == "OK" for r in bundled + (scenes or []))
    if args.json:
        doc = {
            "ok": ok,
            "bundled": bundled,
            "scenes": scenes,
            "example_robot_data": erd,
        }
        json.dump(json_safe(doc), sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0 if ok else 1
    print("Bundled models:")
    for r in bundled:
        _print_check_line(r, model=True)
    if scenes is None:
        print("Bundled scenes: manikin.scene.description not available yet")
    else:
        print("Bundled scenes:")
        for r in scenes:
            what = (
                f"{r['n_obstacles']} obstacles, {r['n_movables']} movables, markers {r['markers']}"
                if r["status"] == "OK" or "n_obstacles" in r
                else ""
            )
            _print_check_line(r, model=False, extra=what)
    print()
    rows = [r for r in bundled if "nq" in r] + [r for r in erd if "nq" in r]
    print(_model_table(rows))
    if args.ranges:
        for r in rows:
            print(f"\n{r['name']} joint ranges (rad or m):")
            for j, rg in json_safe(r["joint_ranges"]).items():
                print(f"  {j:32s} {_fmt_range(rg)}")
    else:
        for r in rows:
            if r.get("head_joints"):
                hj = ", ".join(
                    f"{j} {_fmt_range(rg)}" for j, rg in json_safe(r["head_joints"]).items()
                )
                print(f"{r['name']} head-trunk joints: {hj}")
        print("(joint ranges: `manikin models --ranges` or --json)")
    print(
        f"\nsummary: {'all bundled models and scenes OK' if ok else 'PROBLEMS found (see above)'}"
    )
    return 0 if ok else 1


def _cmd_named_models(args: argparse.Namespace) -> int:
    """``manikin models NAME...``: load (with geometry) and check the named models only, with
    the same check (:func:`_model_record`) as ``manikin models``."""
    from manikin.model.loading import load_model

    recs = []
    for name in args.names:
        m = load_model(name)  # ManikinError -> exit 2 in main()
        recs.append(_model_record(name, m))
    ok = all(r["status"] == "OK" for r in recs)
    if args.json:
        json.dump(json_safe({"ok": ok, "models": recs}), sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0 if ok else 1
    for r in recs:
        _print_check_line(r, model=True)
        for j, rg in json_safe(r["joint_ranges"]).items():
            print(f"      {j:32s} {_fmt_range(rg)}")
    return 0 if ok else 1


def _print_check_line(r: dict[str, Any], model: bool, extra: str = "") -> None:
    if r["status"] == "OK":
        if model:
            extra = (
                f"nq={r['nq']} nv={r['nv']} (base {r['nv_base']} + joints {r['nv_joints']}), "
                f"frames {r['frames_of_interest']}, {r['n_collision_geometries']} collision "
                f"geometries, {r['n_collision_pairs']} pairs"
            )
        print(f"  OK       {r['name']:14s} {extra}")
    else:
        print(f"  PROBLEM  {r['name']:14s} " + "; ".join(r["problems"]))
    for note in r.get("notes", []):
        print(f"           {'':14s} note: {note}")


def _model_table(rows: list[dict[str, Any]]) -> str:
    head = f"{'model':20s} {'nq':>4s} {'nv':>4s} {'base':>4s} {'joints':>6s}  frames of interest"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['name']:20s} {r['nq']:4d} {r['nv']:4d} {r['nv_base']:4d} {r['nv_joints']:6d}  "
            f"{', '.join(r['frames_of_interest']) or '-'}"
        )
    return "\n".join(lines)


# -- view (helper H6; the work is in manikin.viz.viewer.run_view)
# ---------------------------------------


def add_view(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="meshcat view of a scene or a recorded trajectory (live, or one HTML file)",
        description="Show a bundled scene (or .toml scene file) with a model, or animate a "
        "trajectory .npz (model and scene from its metadata: the run records its scene's "
        "description, so it is shown from any folder; --scene FILE overrides it). Without "
        "--html: serve a live viewer, print its URL and wait for Ctrl-C (or SIGTERM). With "
        "--html: write one self-contained HTML file that plays offline.",
    )
    p.add_argument("target", metavar="SCENE_OR_TRAJECTORY")
    p.add_argument("--model", help="model name or URDF path (default: the run's, or manikin_m50)")
    p.add_argument(
        "--scene",
        metavar="FILE",
        help="the run's scene (bundled name or .toml file); wins over the recorded one, with a "
        "warning when they differ",
    )
    p.add_argument("--html", metavar="FILE", help="write the animation to FILE instead")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --html FILE")
    p.add_argument("--fps", type=float, default=30.0, help="animation frame rate, <= 30")
    p.add_argument("--geometry", choices=("collision", "visual"), default="collision")
    p.add_argument(
        "--look-at", metavar="MARKER", help="draw the sight segment to this scene marker"
    )
    p.set_defaults(func=_cmd_view)


def _cmd_view(args: argparse.Namespace) -> int:
    from manikin.viz.viewer import run_view

    return run_view(
        args.target,
        model=args.model,
        html=args.html,
        overwrite=args.overwrite,
        fps=args.fps,
        geometry=args.geometry,
        look_at=args.look_at,
        scene=args.scene,
    )


# -- report (helper H10; the work is in manikin.report.scenarios.run_report)
# ------------------------------


def add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="run the passivity scenarios on manikin_m50; write report.html + verdicts.json",
        description="Run the bundled passivity scenarios (certificates, eq. 4, periodic "
        "counterexample, internal potentials and remedies, KYP, drill-and-lamp guides, "
        "black-box audits) on the 50th-percentile manikin and write DIR/report.html "
        "(self-contained, opens offline) and DIR/verdicts.json. Existing report files are "
        "never replaced without --overwrite. `make run` writes to out/ (the tool's own output "
        "folder) with --overwrite.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random configurations")
    p.add_argument("--overwrite", action="store_true", help="replace existing report files")
    p.add_argument("--quick", action="store_true", help="fewer configurations, shorter runs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--only",
        metavar="KEYS",
        help="comma-separated subset of the scenarios: certificate, eq4, dynamic, "
        "internal_potential, linearised, drill, audit, contacts",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="worker processes for independent scenarios (default: min(2, CPUs); 1: serial, in "
        "this process); the report is the same for every N",
    )
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    """``manikin report``: exit 0 when every verdict is the expected one (or undecided with a
    reason another check decides), 1 when one is unexpected or a scenario could not run."""
    from manikin.report.jobs import default_jobs
    from manikin.report.scenarios import run_report

    res = run_report(
        args.out,
        seed=args.seed,
        quick=args.quick,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        scenarios=None if not args.only else [k.strip() for k in args.only.split(",") if k],
        jobs=default_jobs() if args.jobs is None else args.jobs,
    )
    unexpected = [v for v in res.verdicts if v.as_expected is False]
    missing = [v for v in res.verdicts if v.verdict == "not available"]
    for v in res.verdicts:
        flag = "" if v.as_expected is not False else "   <-- unexpected"
        if v.verdict == "not available":
            flag = f"   <-- {v.meaning}"
        print(f"{v.scenario:18s} {v.architecture:38s} {v.verdict}{flag}")
    print(f"wrote {res.html_path} and {res.json_path} ({res.seconds:.1f} s)")
    if missing:  # a scenario that could not run has not answered: the main job failed
        print(f"{len(missing)} verdict(s) not available: the report is incomplete", file=sys.stderr)
    return 1 if unexpected or missing else 0


# -- ergonomics (issue 13; the work is in manikin.analysis.ergonomics) ---------------------------


def add_ergonomics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ergonomics",
        help="RULA, REBA and visual comfort of a recorded run, per frame",
        description="Score every frame of a trajectory .npz with RULA (McAtamney & Corlett "
        "1993), REBA (Hignett & McAtamney 2000) and the head's visual comfort; print a summary "
        "(or --json), optionally write the per-frame scores back into a copy of the run "
        "(--out), figures (--plots DIR) and a meshcat animation coloured by part score "
        "(--html FILE). Definitions: docs/ergonomics.md.",
    )
    p.add_argument("run", metavar="RUN.npz")
    p.add_argument("--load", type=float, default=0.0, metavar="KG", help="load handled [kg]")
    p.add_argument("--coupling", default="good", help="good (default), fair, poor or unacceptable")
    p.add_argument("--static", action="store_true", help="posture held longer than 1 minute")
    p.add_argument("--repetitions", type=float, default=0.0, metavar="PER_MIN")
    p.add_argument("--shock", action="store_true", help="shock or rapid build-up of force")
    p.add_argument("--rapid-changes", action="store_true", help="REBA: unstable / rapid changes")
    p.add_argument("--seated", action="store_true")
    p.add_argument("--target", metavar="X,Y,Z", help="gaze target [m] for the eye-target angle")
    p.add_argument("--look-at", metavar="MARKER", help="gaze target: a marker of the run's scene")
    p.add_argument(
        "--neutral-tolerance",
        type=float,
        default=0.0,
        metavar="DEG",
        help="trunk upright, neck not in extension, wrist neutral within DEG (default 0)",
    )
    p.add_argument("--model", help="model name or URDF (default: the run's)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--out", metavar="FILE.npz", help="save the run with the score channels")
    p.add_argument("--plots", metavar="DIR", help="write the figures into DIR")
    p.add_argument("--html", metavar="FILE", help="write the coloured animation to FILE")
    p.add_argument("--method", choices=("rula", "reba"), default="rula", help="for --html")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.set_defaults(func=_cmd_ergonomics)


def _cmd_ergonomics(args: argparse.Namespace) -> int:
    from manikin.analysis.ergonomics.cli import run_ergonomics

    return run_ergonomics(args)


# -- plan (issue 11; the work is in manikin.planning) ---------------------------------------------


def add_plan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="run the blackboard multi-agent planner on a scenario (aircraft_trap, cockpit_trap, "
        "wall)",
        description="Run the multi-agent planner of the paper's §II-III on SCENARIO and print "
        "success, ticks, wall time, final visibility and cone angle, head dispersion, clearance "
        "and path length. --out DIR writes summary.json, log.json, trajectory.npz and "
        "criteria.png; --html FILE an offline meshcat animation. Nothing is overwritten "
        "without --overwrite.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="aircraft_trap, cockpit_trap or wall")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--out", metavar="DIR", help="output folder (created)")
    p.add_argument("--html", metavar="FILE", help="write an offline HTML animation")
    p.add_argument("--seed", type=int, default=None, help="seeded random start (default: bundled)")
    p.add_argument("--agents", metavar="FILE", help="agents file (JSON/TOML, docs/planning.md)")
    p.add_argument("--operator", action="store_true", help="add the scripted operator agent")
    p.add_argument("--max-ticks", type=int, default=3000, help="tick budget (default 3000)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    p.add_argument("--live", action="store_true",
                   help="run continuously with the live master-agent page (docs/live.md); "
                   "--out DIR then receives the saves")
    p.add_argument("--port", type=int, default=8710, help="--live: page port (default 8710)")
    p.add_argument("--host", default="127.0.0.1",
                   help="--live: address to listen on (default 127.0.0.1; others need "
                   "--allow-remote)")
    p.add_argument("--allow-remote", action="store_true",
                   help="--live: allow a --host other than localhost (no authentication)")
    p.add_argument("--tick-hz", type=float, default=20.0,
                   help="--live: planner ticks per second (default 20)")
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    """``manikin plan``: exit 0 on success, 1 when the planner did not succeed."""
    from manikin.planning.run import _safe, run_scenario

    if args.live:
        from manikin.planning.live import run_live
        from manikin.planning.run import read_agents_file

        spec = read_agents_file(args.agents) if args.agents else None
        return run_live(args.scenario, port=args.port, host=args.host,
                        allow_remote=args.allow_remote, seed=args.seed, operator=args.operator,
                        spec=spec, max_ticks=args.max_ticks, tick_hz=args.tick_hz, out=args.out)
    s = run_scenario(
        args.scenario,
        out=args.out,
        html=args.html,
        seed=args.seed,
        agents_file=args.agents,
        overwrite=args.overwrite,
        operator=args.operator,
        max_ticks=args.max_ticks,
    )
    if args.json:
        print(json.dumps(_safe(s), indent=2))
    else:
        print(
            f"{s['scenario']}: {s['status']} after {s['ticks']} ticks, "
            f"{s['wall_time_s']:.2f} s ({s['ms_per_tick']:.2f} ms/tick), {s['dof']} DOF"
        )
        for k, v in s["final"].items():
            print(f"  {k:22s} {v:.4g}")
        for k in (
            "visible",
            "cone_angle_deg",
            "gaze_angle_deg",
            "min_clearance_m",
            "base_path_length_m",
            "object_path_length_m",
        ):
            if k in s:
                print(f"  {k:22s} {s[k]}")
        if "head_dispersion_rad" in s:
            print(f"  head dispersion (rad)  {s['head_dispersion_rad']}")
        if s["local_minimum"]:
            lm = s["local_minimum"]
            print(
                f"  local minimum at tick {lm['tick']}: cancelling {lm['cancelling']}, "
                f"quiet {lm['quiet']}, at joint limits {lm.get('at_joint_limits', [])}"
            )
    return 0 if s["success"] else 1
# -- sweep ---------------------------------------------------------------------------------------


def add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a parameter sweep of an experiment on Dask (docs/sweeps.md)",
        description="Run the tasks of a sweep spec (TOML file or bundled name, e.g. "
        "'reliability') on a local Dask cluster, an existing one, or in this process.",
    )
    p.add_argument("spec", metavar="SPEC", help="spec file (.toml) or bundled spec name")
    p.add_argument("--out", metavar="DIR", help="result folder (default: out/sweep_<name>)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:8786), or 'synchronous' (in this process); "
        "default: a local cluster of --workers processes",
    )
    p.add_argument("--workers", type=int, default=2, help="local cluster size (default 2)")
    p.add_argument("--limit", type=int, help="run only the spec's first N tasks")
    p.add_argument("--resume", action="store_true", help="skip the tasks already finished")
    p.add_argument("--overwrite", action="store_true", help="replace a previous sweep in DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--chunk",
        type=int,
        default=1,
        help="tasks per Dask task (default 1; more saves a scheduler round trip per task)",
    )
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from manikin.experiments.sweep import load_spec, run_sweep

    spec = load_spec(args.spec)
    out = args.out or f"out/sweep_{spec.name}"
    res = run_sweep(
        spec,
        out,
        scheduler=args.scheduler,
        workers=args.workers,
        resume=args.resume,
        overwrite=args.overwrite,
        limit=args.limit,
        progress=not args.no_progress,
        chunk=args.chunk,
    )
    s = res.summary
    print(
        f"{res.n_tasks} tasks ({res.n_skipped} already done, {res.n_run} run in "
        f"{res.seconds:.1f} s): {s['status']}; {len(s['violations'])} check violation(s)"
    )
    for v in s["violations"][:20]:
        print(f"  {v['task_id']} seed={v['seed']} {v['check']}: {v['value']}")
    print(f"wrote {out}/results.parquet and {out}/summary.json")
    return 1 if s["violations"] else 0


# -- entry point ---------------------------------------------------------------------------------

#: Functions that each add one subcommand to the sub-parsers (append yours).
# -- mocap (issue 12; the work is in manikin.inputs.mocap.run.run_mocap) --------------------------


def add_mocap(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mocap",
        help="drive the manikin with a motion capture (C3D markers or BVH joint channels)",
        description="Read FILE (.c3d marker tracks or .bvh joint channels), calibrate and scale "
        "the manikin (C3D) or map the skeleton (BVH), track the recording through the passive "
        "control step with joint limits and floor (and --scene) contacts, and write the "
        "trajectory (npz), summary.json and plots to --out.",
    )
    p.add_argument("file", metavar="FILE.c3d|FILE.bvh")
    p.add_argument("--markerset", default="plug_in_gait", metavar="NAME|FILE")
    p.add_argument("--static", metavar="FILE", help="static trial (default: the first frames)")
    p.add_argument("--model", default="auto", metavar="NAME|auto")
    p.add_argument("--scene", metavar="NAME|FILE", help="obstacles besides the floor")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output folder (refused if it already holds trajectory.npz, summary.json or the "
        "plots; other files in it are never touched)",
    )
    p.add_argument("--html", metavar="FILE", help="meshcat animation with the recorded markers")
    p.add_argument("--start", type=float, metavar="S")
    p.add_argument("--end", type=float, metavar="S")
    p.add_argument("--sex", choices=("male", "female"), default="male")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace this command's own files in --out (only those) and an existing --html",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_mocap)


def _cmd_mocap(args: argparse.Namespace) -> int:
    from manikin.inputs.mocap.run import run_mocap

    s = run_mocap(
        args.file,
        markerset=args.markerset,
        static=args.static,
        model=args.model,
        scene=args.scene,
        out=args.out,
        html=args.html,
        start=args.start,
        end=args.end,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        sex=args.sex,
    )
    if args.json:
        print(json.dumps(json_safe(s), indent=1, default=str))
    else:
        for name, st in (s.get("segment_error_mm") or s.get("joint_angle_error_deg") or {}).items():
            med, p95 = st["median"], st["p95"]
            f = lambda x: "   n/a" if x is None else f"{x:6.1f}"  # noqa: E731
            print(f"{name:28s} median {f(med)}  p95 {f(p95)}")
        print("joint limits:", s["joint_limits"])
        print("contacts:", s["contacts"])
        print("energy balance: relative residual", s["energy_balance"]["relative_residual"])
        print("speed:", s["speed"])
        if s.get("infeasible_stretches"):
            print(f"{len(s['infeasible_stretches'])} stretch(es) the manikin could not follow")
    return 0


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    add_models,
    add_view,
    add_report,
    add_ergonomics,
    add_mocap,
    add_plan,
    add_sweep,
]


def build_parser() -> argparse.ArgumentParser:
    from manikin._version import __version__

    parser = argparse.ArgumentParser(
        prog="manikin",
        description="Whole-body kinematics of manikins and robots in a digital mock-up.",
    )
    parser.add_argument("--version", action="version", version=f"manikin {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (also used by the console script)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.showwarning = _warn_to_stderr  # type: ignore[assignment]
        try:
            return int(args.func(args) or 0)
        except ManikinError as exc:
            print(f"manikin {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:  # unreadable / unwritable path, disk full, …
            where = f" {exc.filename!r}" if exc.filename else ""
            print(
                f"manikin {args.command}: error: cannot access{where}: "
                f"{exc.strerror or exc}. Check the path and its permissions.",
                file=sys.stderr,
            )
            return 2


def _warn_to_stderr(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
