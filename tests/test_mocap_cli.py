"""``manikin mocap`` end to end on a short window of the tennis serve, and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from manikin.cli import main
from manikin.sim.trajectory import Trajectory

DATA = Path(__file__).parent / "data" / "mocap"
C3D = DATA / "kinematics_tennis_serve.c3d"


def test_cli_mocap_writes_trajectory_summary_plots_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["mocap", str(C3D), "--end", "0.4", "--out", str(out), "--no-progress", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert {p.name for p in out.iterdir()} == {
        "trajectory.npz",
        "summary.json",
        "tracking_error.png",
        "joint_angles.png",
    }
    tr = Trajectory.load(out / "trajectory.npz")
    assert len(tr) == 21 and tr.channels["marker_error"].shape == (21, 39)
    assert s["joint_limits"]["frames_violating_1e-6_rad"] == 0
    assert s["contacts"]["frames_penetrating_1mm"] == 0
    assert s["energy_balance"]["relative_residual"] <= 1e-3
    assert s["segment_error_mm"]["seg:head"]["median"] < 15.0
    before = (out / "summary.json").read_text()
    rc = main(["mocap", str(C3D), "--end", "0.4", "--out", str(out), "--no-progress"])
    assert rc == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "summary.json").read_text() == before


def test_cli_mocap_bad_inputs_write_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.c3d"
    raw = C3D.read_bytes()
    bad.write_bytes(raw[: len(raw) // 3])
    out = tmp_path / "o1"
    assert main(["mocap", str(bad), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "truncated" in err and str(bad) in err
    assert not out.exists()
    other = tmp_path / "notes.txt"
    other.write_text("x")
    assert main(["mocap", str(other), "--out", str(out), "--no-progress"]) == 2
    assert "neither a C3D" in capsys.readouterr().err
    ms = tmp_path / "ms.toml"
    ms.write_text(
        '[markerset]\nname = "needs_more"\n[[segment]]\nname = "pelvis"\nbody = "pelvis"\n'
        'origin = ["LASI", "RASI"]\nprimary = ["y", ["RASI"], ["LASI"]]\n'
        'secondary = ["x", ["SACR"], ["LASI"]]\nmarkers = ["LASI", "RASI", "SACR"]\n'
    )
    assert main(["mocap", str(C3D), "--markerset", str(ms), "--out", str(out)]) == 2
    assert "SACR" in capsys.readouterr().err
    assert not out.exists()
    assert not np.any([p.name == "o1" for p in tmp_path.iterdir()])


def test_html_animation_draws_the_recorded_markers(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from manikin.inputs.mocap.run import run_mocap
    from test_viz import _commands

    html = tmp_path / "serve.html"
    s = run_mocap(C3D, end=0.2, html=html, progress=False)
    assert s["html"] == str(html)
    cmds = _commands(html.read_text())
    (anim,) = [c for c in cmds if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    assert "/meshcat/overlays/markers/m0" in clips and "/meshcat/overlays/markers/m38" in clips
    keys = {tr["name"]: tr for tr in clips["/meshcat/overlays/markers/m0"]["tracks"]}
    pos = keys[".position"]["keys"]
    # marker 0 of the tracked order is the pelvis' LASI; its first key is the recorded position
    from manikin.inputs.mocap import read_c3d

    first = read_c3d(C3D).marker("LASI")[0]
    assert np.allclose(pos[0]["value"], first, atol=1e-5)


def test_model_option_percentile_manikin_versus_scaled(tmp_path):
    from manikin.inputs.mocap.run import run_mocap

    fixed = run_mocap(C3D, end=0.2, model="manikin_m50")
    auto = run_mocap(C3D, end=0.2)
    assert fixed["calibration"]["stature_m"] == 1.74  # the table's 50th-percentile male
    assert abs(auto["calibration"]["stature_m"] - 1.60) < 0.02
    # the subject-scaled manikin follows the legs better than the percentile one
    for seg in ("seg:left_thigh", "seg:right_thigh", "seg:right_shank"):
        assert auto["segment_error_mm"][seg]["median"] < fixed["segment_error_mm"][seg]["median"]


def test_cli_mocap_overwrite_replaces_only_its_own_files(tmp_path, capsys):
    """--overwrite rewrites the four output files and leaves a user's other files (and
    sub-folders) in the output folder untouched; without it, an existing output is refused."""
    from manikin.inputs.mocap.run import OUTPUT_FILES

    out = tmp_path / "run"
    (out / "mine").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes")
    (out / "mine" / "data.csv").write_text("1,2,3")
    (out / "summary.json").write_text("old summary")
    args = ["mocap", str(C3D), "--end", "0.2", "--out", str(out), "--no-progress"]
    assert main(args) == 2  # summary.json exists: refused, named, nothing written
    err = capsys.readouterr().err
    assert "summary.json" in err and "--overwrite" in err
    assert (out / "summary.json").read_text() == "old summary"
    assert not (out / "trajectory.npz").exists()
    assert main([*args, "--overwrite"]) == 0
    capsys.readouterr()
    assert {p.name for p in out.iterdir()} == {*OUTPUT_FILES, "notes.txt", "mine"}
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "mine" / "data.csv").read_text() == "1,2,3"
    s = json.loads((out / "summary.json").read_text())
    assert s["recording"]["frames"] == len(Trajectory.load(out / "trajectory.npz"))
    # an output folder with other files but none of ours needs no --overwrite
    out2 = tmp_path / "run2"
    out2.mkdir()
    (out2 / "keep.txt").write_text("k")
    assert main(["mocap", str(C3D), "--end", "0.1", "--out", str(out2), "--no-progress"]) == 0
    assert (out2 / "keep.txt").read_text() == "k" and (out2 / "trajectory.npz").exists()
    # --out naming a file is refused
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["mocap", str(C3D), "--end", "0.1", "--out", str(f), "--no-progress"]) == 2
    assert "not a folder" in capsys.readouterr().err and f.read_text() == "x"
