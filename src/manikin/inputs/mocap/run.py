"""The pipeline behind ``manikin mocap``: read → calibrate/retarget → track → outputs.

Outputs in ``out`` (refused when the folder exists, unless ``overwrite``): ``trajectory.npz``
(:class:`~manikin.Trajectory` with the tracking channels), ``summary.json``,
``tracking_error.png`` (per segment or joint, over time), ``joint_angles.png``; with ``html``,
a meshcat animation with the recorded markers drawn beside the manikin.  Every input is read
and checked before anything is written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from manikin.errors import InvalidInputError
from manikin.inputs.mocap.errors import OutputExistsError
from manikin.inputs.mocap.recording import Recording
from manikin.sim.trajectory import Trajectory

__all__ = ["run_mocap", "summarize", "infeasible_stretches", "PENETRATION_TOL_M", "LIMIT_TOL_RAD"]

PENETRATION_TOL_M = 1e-3
LIMIT_TOL_RAD = 1e-6


def infeasible_stretches(
    traj: Trajectory,
    errors: np.ndarray,
    names: list[str],
    threshold: float,
    min_frames: int = 3,
) -> list[dict[str, Any]]:
    """Stretches of ≥ ``min_frames`` frames where some port's error exceeds ``threshold``,
    with the ports concerned and the constraint rows that pushed (λ > 0) during the stretch."""
    bad = np.nan_to_num(errors, nan=0.0) > threshold  # (N, n_ports)
    any_bad = bad.any(axis=1)
    out = []
    k, N = 0, len(any_bad)
    while k < N:
        if not any_bad[k]:
            k += 1
            continue
        a = k
        while k < N and any_bad[k]:
            k += 1
        b = k
        if b - a < min_frames:
            continue
        ports = [names[i] for i in np.flatnonzero(bad[a:b].any(axis=0))]
        worst = {
            names[i]: float(np.nanmax(errors[a:b, i])) for i in np.flatnonzero(bad[a:b].any(axis=0))
        }
        rows: dict[str, int] = {}
        for r in range(a, b):
            for nm, lam in zip(traj.lam_names[r], traj.lam[r], strict=True):
                if nm and lam > 1e-9:
                    rows[str(nm)] = rows.get(str(nm), 0) + 1
        top = sorted(rows.items(), key=lambda kv: -kv[1])[:12]
        out.append(
            {
                "t_start_s": float(traj.t[a]),
                "t_end_s": float(traj.t[b - 1]),
                "frames": int(b - a),
                "ports": ports,
                "worst_error": worst,
                "constraints_active": {k2: v for k2, v in top},
                "kind": "constrained" if rows else "kinematic mismatch (no constraint active)",
            }
        )
    return out


def balance_report(traj: Trajectory) -> dict[str, Any]:
    """With Balance on: the CoM projection against the support polygon (``com_margin``, m,
    > 0 inside), and where the balance rows held the motion back — the frames with a
    ``balance:*`` row pushing (λ > 0), their first and last times, the rows, and the
    shortfall: the largest segment tracking error over those frames [m] per segment."""
    cm = traj.channels["com_margin"]
    fin = cm[np.isfinite(cm)]
    held = np.zeros(len(traj), dtype=bool)
    rows: dict[str, int] = {}
    for k in range(len(traj)):
        for nm, lam in zip(traj.lam_names[k], traj.lam[k], strict=True):
            if str(nm).startswith("balance:") and lam > 1e-9:
                held[k] = True
                rows[str(nm)] = rows.get(str(nm), 0) + 1
    seg = traj.channels.get("segment_error")
    short: dict[str, float] = {}
    if seg is not None and held.any():
        with np.errstate(invalid="ignore"):
            worst = np.nanmax(np.where(held[:, None], seg, np.nan), axis=0)
        short = {n: float(w) for n, w in zip(traj.port_names, worst, strict=True)}
    t = traj.t
    return {
        "margin_m": traj.metadata.get("parameters", {}).get("balance_margin"),
        "min_com_margin_m": float(fin.min()) if fin.size else None,
        "frames_outside_by_1mm": int(np.sum(fin < -1e-3)),
        "frames_without_support": int(np.sum(~np.isfinite(cm))),
        "frames_held_by_balance": int(held.sum()),
        "held_t_first_s": float(t[held][0]) if held.any() else None,
        "held_t_last_s": float(t[held][-1]) if held.any() else None,
        "rows": rows,
        "shortfall_m": short,
        "feasible": not held.any(),
    }


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def summarize(traj: Trajectory, threshold: float = 0.03) -> dict[str, Any]:
    """Figures of a tracked run: per-segment and per-marker errors (median, 95th percentile,
    max) [mm], joint-limit and penetration statistics, energy balance, speed, infeasible
    stretches."""
    from manikin.inputs.mocap.tracking import mocap_energy_balance

    meta = traj.metadata.get("mocap", {})
    out: dict[str, Any] = {"kind": meta.get("kind", "markers")}
    ch = traj.channels
    if "segment_error" in ch:
        seg = ch["segment_error"]
        out["segment_error_mm"] = {
            n: {k: (None if v is None else 1e3 * v) for k, v in _stats(seg[:, i]).items()}
            for i, n in enumerate(traj.port_names)
        }
        me = ch["marker_error"]
        out["marker_error_mm"] = {
            n: {k: (None if v is None else 1e3 * v) for k, v in _stats(me[:, i]).items()}
            for i, n in enumerate(meta.get("markers", []))
        }
        out["marker_error_all_mm"] = {
            k: (None if v is None else 1e3 * v) for k, v in _stats(me.ravel()).items()
        }
        out["infeasible_stretches"] = infeasible_stretches(
            traj, seg, list(traj.port_names), threshold
        )
        out["infeasible_threshold_mm"] = 1e3 * threshold
    if "joint_angle_error" in ch:
        ja = ch["joint_angle_error"]
        out["joint_angle_error_deg"] = {
            n: {
                k: (None if v is None else float(np.degrees(v)))
                for k, v in _stats(ja[:, i]).items()
            }
            for i, n in enumerate(meta.get("retargeted_joints", []))
        }
        out["joint_angle_error_within_range_deg"] = meta.get(
            "joint_angle_error_within_range_deg", {}
        )
    viol = ch.get("joint_limit_violation", np.zeros(len(traj)))
    out["joint_limits"] = {
        "max_violation_rad": float(np.max(viol)) if viol.size else 0.0,
        "frames_violating_1e-6_rad": int(np.sum(viol > LIMIT_TOL_RAD)),
        "frames_with_an_active_limit": int(
            sum(
                any(
                    str(n).startswith("joint_limit") and lam > 1e-9
                    for n, lam in zip(nr, lr, strict=True)
                )
                for nr, lr in zip(traj.lam_names, traj.lam, strict=True)
            )
        ),
    }
    md = traj.min_distance
    fin = md[np.isfinite(md)]
    out["contacts"] = {
        "min_distance_m": float(fin.min()) if fin.size else None,
        "max_penetration_m": float(max(0.0, -fin.min())) if fin.size else 0.0,
        "frames_penetrating_1mm": int(np.sum(fin < -PENETRATION_TOL_M)),
    }
    if "com_margin" in ch:
        out["balance"] = balance_report(traj)
    eb = mocap_energy_balance(traj)
    out["energy_balance"] = eb.as_dict()
    out["energy_balance"]["hold_steps_creating_energy"] = meta.get("hold_steps_creating_energy")
    cpu = meta.get("cpu_time_s")
    wall = meta.get("wall_time_s")
    dur = float(traj.t[-1] - traj.t[0])
    out["speed"] = {
        "recording_duration_s": dur,
        "frames": len(traj),
        "substeps": traj.metadata.get("parameters", {}).get("substeps"),
        "cpu_time_s": cpu,
        "wall_time_s": wall,
        "cpu_ms_per_frame": None if cpu is None else 1e3 * cpu / len(traj),
        "real_time_factor_cpu": None if not cpu else dur / cpu,
    }
    out["status"] = traj.status
    return out


def _plots(traj: Trajectory, out: Path, summary: dict[str, Any]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    ch = traj.channels
    t = traj.t
    fig, ax = plt.subplots(figsize=(10, 5))
    if "segment_error" in ch:
        for i, n in enumerate(traj.port_names):
            ax.plot(t, 1e3 * ch["segment_error"][:, i], lw=0.8, label=n.replace("seg:", ""))
        ax.set_ylabel("RMS marker tracking error [mm]")
        ax.set_title("tracking error per segment")
    else:
        names = traj.metadata["mocap"].get("retargeted_joints", [])
        for i, n in enumerate(names):
            ax.plot(t, np.degrees(ch["joint_angle_error"][:, i]), lw=0.6, label=n)
        ax.set_ylabel("joint-angle error [deg]")
        ax.set_title("joint-angle error against the recording")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    p = out / "tracking_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p.name)
    fig, ax = plt.subplots(figsize=(10, 6))
    ang = ch["joint_angles"]
    for i, n in enumerate(traj.metadata["mocap"]["joint_names"]):
        ax.plot(t, np.degrees(ang[:, i]), lw=0.6, label=n)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("joint angle [deg]")
    ax.set_title("manikin joint angles")
    ax.legend(fontsize=5, ncol=4)
    fig.tight_layout()
    p = out / "joint_angles.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p.name)
    return files


def _html(
    traj: Trajectory,
    model: Any,
    scene: Any,
    markers: np.ndarray | None,
    path: Path,
    overwrite: bool,
) -> None:
    from manikin.viz.viewer import Viewer

    with Viewer() as v:
        if scene is not None:
            v.show_scene(scene)
        name = v.show_model(model, traj.q[0], geometry="collision")
        v.animate(traj, name=name, marker_tracks=markers, progress=False)
        v.save_html(path, overwrite=overwrite)


#: The files ``run_mocap`` writes into ``out`` (``--overwrite`` replaces these and nothing else).
OUTPUT_FILES = ("trajectory.npz", "summary.json", "tracking_error.png", "joint_angles.png")


def _check_out(outp: Path, overwrite: bool) -> None:
    """``out`` must be a folder (or not exist); without ``overwrite`` none of
    :data:`OUTPUT_FILES` may be in it already.  Other files in it are never touched."""
    if outp.exists() and not outp.is_dir():
        raise OutputExistsError(
            f"--out {str(outp)!r} is a file, not a folder; choose a folder for the outputs."
        )
    mine = [n for n in OUTPUT_FILES if (outp / n).exists()]
    if mine and not overwrite:
        raise OutputExistsError(
            f"output folder {str(outp)!r} already holds {', '.join(mine)}; pass --overwrite to "
            "replace these files (only these: other files in the folder are kept) or choose "
            "another --out."
        )
    for n in mine:
        if (outp / n).is_dir():
            raise OutputExistsError(
                f"{str(outp / n)!r} is a folder; move it away, the mocap output needs that name."
            )


def run_mocap(
    path: str | os.PathLike,
    *,
    markerset: str = "plug_in_gait",
    static: str | os.PathLike | None = None,
    model: str = "auto",
    scene: str | None = None,
    out: str | os.PathLike | None = None,
    html: str | os.PathLike | None = None,
    start: float | None = None,
    end: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
    sex: str = "male",
    options: Any = None,
    skeleton_map: str = "cmu",
) -> dict[str, Any]:
    """Run the whole pipeline; returns the summary (also written to ``out/summary.json``)."""
    from manikin.inputs.mocap import read_recording

    outp = Path(out) if out is not None else None
    if outp is not None:
        _check_out(outp, overwrite)
    htmlp = Path(html) if html is not None else None
    if htmlp is not None and htmlp.exists() and not overwrite:
        raise OutputExistsError(
            f"{str(htmlp)!r} exists; pass --overwrite or choose another --html."
        )
    rec: Recording = read_recording(path)
    if start is not None or end is not None:
        rec = rec.window(start, end)
    if rec.kind == "markers":
        from manikin.inputs.mocap.calibration import calibrate
        from manikin.inputs.mocap.markerset import load_markerset
        from manikin.inputs.mocap.tracking import TrackingOptions, track, tracking_scene

        ms = load_markerset(markerset)
        ms.check(rec)
        st = read_recording(static) if static is not None else None
        if st is not None and st.kind != "markers":
            raise InvalidInputError(f"static trial {str(static)!r} is not a marker file (C3D).")
        stature = None
        if model != "auto":
            from manikin.model.anthropometry import ManikinParameters
            from manikin.model.loading import MANIKIN_PERCENTILES

            if model not in MANIKIN_PERCENTILES:
                raise InvalidInputError(
                    f"--model {model!r}: motion capture drives a generated manikin; use --model "
                    f"auto (scaled to the subject) or one of {sorted(MANIKIN_PERCENTILES)} (its "
                    "stature and sex, the table's proportions)."
                )
            msex, pct = MANIKIN_PERCENTILES[model]
            stature = ManikinParameters.from_percentile(msex, pct).stature_m
            sex = msex
        cal = calibrate(
            rec, ms, static=st, sex=sex, stature_m=stature, scale_segments=model == "auto"
        )
        opt = options or TrackingOptions()
        opt.progress = progress
        traj = track(rec, cal, scene=scene, options=opt)
        mdl = cal.model
        sc = tracking_scene(scene, opt.floor)
        markers = rec.marker_array(traj.metadata["mocap"]["markers"])
        summary = {"calibration": cal.summary()}
    else:
        from manikin.inputs.mocap.retarget import retarget

        res = retarget(
            rec, skeleton_map=skeleton_map, scene=scene, progress=progress, sex=sex, options=options
        )
        traj, mdl, sc = res.trajectory, res.model, res.scene
        markers = res.joint_positions
        summary = {"retarget": res.summary()}
    summary = {"recording": rec.summary(), **summary, **summarize(traj)}
    from manikin._json import json_safe

    if outp is not None:  # only OUTPUT_FILES are (re)written: a user's other files stay
        outp.mkdir(parents=True, exist_ok=True)
        traj.save(outp / "trajectory.npz")
        summary["plots"] = _plots(traj, outp, summary)
        (outp / "summary.json").write_text(
            json.dumps(json_safe(summary), indent=1, default=str), encoding="utf-8"
        )
    if htmlp is not None:
        _html(traj, mdl, sc, markers, htmlp, overwrite)
        summary["html"] = str(htmlp)
    return summary
