"""The live master-agent page's back end (manikin.planning.live), without a browser: changes from
the page go through Master.submit and the log; validation; the operator's increments equal an
operator file's; the intermediate target; saving and the byte-identical replay; the server's
local-only guards; the command's shutdown (SIGTERM, SIGINT, the page's Quit) without strays.
The browser test is tests/test_live_browser.py."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from manikin.planning import build
from manikin.planning.errors import (
    AgentRateError,
    NormalisationError,
    PlanningError,
    TargetOutsideSceneError,
)
from manikin.planning.live import (
    LiveInputError,
    LiveServer,
    LiveSession,
    live_ops,
    make_live,
    parse_message,
    replay,
)
from manikin.planning.master import Change, Master

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session():
    """aircraft_trap, stopped (ticks driven by the test), no meshcat server."""
    s = LiveSession("aircraft_trap", viewer=False, autostart=False)
    yield s
    s.close()


def _submit(s: LiveSession, msg: dict) -> None:
    kind, change = parse_message(msg)
    assert kind == "change"
    s.submit(change)


def test_page_values_are_refused_with_the_planner_message_and_the_run_goes_on(session):
    s = session
    s.reset()
    s.step()
    for bad, exc, words in [
        ({"op": "rate", "agent": "Visual", "value": "abc"}, AgentRateError, "'abc'"),
        ({"op": "rate", "agent": "Visual", "value": "-1"}, AgentRateError, "-1"),
        ({"op": "rate", "agent": "Visual", "value": "2.5"}, AgentRateError, "2.5"),
        ({"op": "delta_pos", "value": "abc"}, NormalisationError, "not a number"),
        ({"op": "delta_or", "value": "-0.1"}, NormalisationError, "positive"),
        ({"op": "state", "agent": "Visual", "value": "sleep"}, PlanningError, "'work'"),
        ({"op": "rate", "agent": "Nobody", "value": 2}, KeyError, "Visual"),
        ({"op": "operator", "value": [1, 2]}, LiveInputError, "6"),
        ({"op": "operator", "value": [0, 0, float("nan"), 0, 0, 0]}, LiveInputError, "finite"),
        ({"op": "target", "value": [50.0, 0.0]}, TargetOutsideSceneError, "outside"),
    ]:
        with pytest.raises(exc, match=re.escape(words)):
            _submit(s, bad)
    for bad in ("x", [1], {"op": "fly"}, {"op": "rate", "value": 2}):
        with pytest.raises(LiveInputError):
            parse_message(bad)
    k = s.master.bb.tick
    rec = s.step()  # nothing refused was queued: the run goes on unchanged
    assert rec["tick"] == k and rec["changes"] == []
    _submit(s, {"op": "rate", "agent": "Visual", "value": "2"})
    rec = s.step()
    assert rec["changes"][0]["op"] == "rate" and rec["changes"][0]["value"] == 2
    assert s.master.agent("Visual").rate == 2


def test_pause_stops_the_contributions_from_the_next_tick(session):
    s = session
    s.reset()
    for _ in range(3):
        assert "Repulsion" in s.step()["acted"]
    _submit(s, {"op": "state", "agent": "Repulsion", "value": "pause"})
    recs = [s.step() for _ in range(4)]
    assert recs[0]["changes"][0] == {
        "op": "state",
        "agent": "Repulsion",
        "value": "pause",
        "tick": None,
        "applied_at": recs[0]["tick"],
    }
    assert all(
        "Repulsion" not in r["acted"] and "Repulsion" not in r["contributions"] for r in recs
    )
    _submit(s, {"op": "state", "agent": "Repulsion", "value": "work"})
    assert "Repulsion" in s.step()["acted"]


def test_operator_keys_are_operator_file_rows_normalised_by_delta_pos(session, tmp_path):
    """A key press = an increment handed to the operator agent: its contribution is clipped to
    Δ_pos exactly, and the run equals an offline run fed the same increments by an operator
    file (the scripted route of manikin.planning.operator_io)."""
    s = session
    s.reset()
    dp = s.master.bb.delta_pos
    for name in ("Repulsion", "Visual", "Cone"):
        _submit(s, {"op": "state", "agent": name, "value": "pause"})
    s.step()
    presses = {2: [5 * dp, 0, 0, 0, 0, 0], 3: [0, -dp / 2, 0, 0, 0, 0], 6: [0, 0, 0, 0, 0, 1.0]}
    recs = []
    for k in range(1, 9):
        if k in presses:
            _submit(s, {"op": "operator", "value": presses[k]})
        recs.append(s.step())
    op = {r["tick"]: r["contributions"].get("Operator") for r in recs}
    assert op[2] == {"base": [dp, 0.0, 0.0]}  # 5 Δ_pos asked, Δ_pos moved
    assert op[3] == {"base": [0.0, -dp / 2, 0.0]}  # under Δ_pos: as asked
    assert op[6] == {"base": [0.0, 0.0, s.master.bb.delta_or]}  # 1 rad asked, Δ_or turned
    assert op[4] is None or op[4] == {}
    moved = np.array(s.qs[3][:3]) - np.array(s.qs[2][:3])
    assert moved[0] > 0.5 * dp and abs(moved[1]) < 1e-9  # realised along +x

    # the same increments as an operator file, in an offline master built the same way
    csv = tmp_path / "keys.csv"
    rows = ["tick,dx,dy,dz,droll,dpitch,dyaw"] + [
        f"{k},{','.join(repr(float(x)) for x in v)}" for k, v in presses.items()
    ]
    csv.write_text("\n".join(rows) + "\n")
    from manikin.planning.agents import Operator
    from manikin.planning.operator_io import read_operator_file

    m = build("aircraft_trap")
    m.agents.append(Operator("Operator", 1, leading="base", stream=read_operator_file(csv)))
    for name in ("Repulsion", "Visual", "Cone"):
        m.agent(name).state = "pause"
    qs = [m.bb.q.copy()]
    for _ in range(9):
        m.tick()
        qs.append(m.bb.q.copy())
    assert np.array_equal(np.array(qs), np.array(s.qs))
    off = {r["tick"]: r["contributions"].get("Operator") for r in m.log}
    assert all(off[k] == op[k] for k in op)


def test_click_target_leads_the_trunk_there_then_clears(session):
    s = session
    s.reset()
    for name in ("Repulsion", "Visual", "Cone"):
        _submit(s, {"op": "state", "agent": name, "value": "pause"})
    s.step()
    goal = np.array([-0.15, 0.10])
    _submit(s, {"op": "target", "value": goal.tolist()})
    rec = s.step()
    assert rec["changes"][0]["value"] == [-0.15, 0.10, 0.0]  # z completed at submission
    d0 = np.linalg.norm(s.master.bb.variables["base"][:2] - goal)
    for _ in range(200):
        s.step()
        if s.master.bb.targets["live_target"] is None:
            break
    d1 = np.linalg.norm(s.master.bb.variables["base"][:2] - goal)
    assert s.master.bb.targets["live_target"] is None, "the waypoint was never reached"
    assert d0 > 0.05 and d1 <= 0.02 + 1e-9


def test_saved_run_replays_byte_for_byte(tmp_path):
    """Changes of every kind at various ticks, some from a scheduled change script (agents spec),
    one submitted while an agent was paused; the replay equals the log text and q exactly."""
    spec = {"changes": [{"tick": 4, "op": "rate", "agent": "Cone", "value": 2}]}
    with LiveSession("aircraft_trap", seed=3, viewer=False, autostart=False, spec=spec) as s:
        plan = {
            1: [{"op": "rate", "agent": "Visual", "value": "3"}],
            2: [{"op": "operator", "value": [0.02, 0.01, 0, 0, 0, 0.05]}],
            4: [
                {"op": "state", "agent": "Repulsion", "value": "pause"},
                {"op": "delta_pos", "value": "0.006"},
            ],
            6: [{"op": "target", "value": [0.2, 0.3]}],
            7: [
                {"op": "delta_or", "value": 0.02},
                {"op": "state", "agent": "Repulsion", "value": "work"},
            ],
        }
        for k in range(12):
            for msg in plan.get(k, []):
                _submit(s, msg)
            s.step()
        dest = s.save(tmp_path / "run")
        saved_q = np.array(s.qs)
        with pytest.raises(Exception, match="not an empty folder"):
            s.save(tmp_path / "run")  # nothing is overwritten
    log = json.loads((dest / "log.json").read_text())
    assert [c["op"] for r in log for c in r["changes"]] == [
        "rate",
        "operator",
        "rate",
        "state",
        "delta_pos",
        "target",
        "delta_or",
        "state",
    ]
    m, qs = replay(dest)
    assert m.log_json() == (dest / "log.json").read_text()
    assert np.array_equal(qs, saved_q)
    from manikin.sim.trajectory import Trajectory

    traj = Trajectory.load(dest / "trajectory.npz")
    assert np.array_equal(traj.q, saved_q)
    # a changed log does not replay to itself (the check can fail)
    log[5]["changes"] = [
        {"op": "rate", "agent": "Visual", "value": 1, "tick": None, "applied_at": 5}
    ]
    m2, _ = replay(json.loads((dest / "session.json").read_text()), log)
    assert m2.log_json() != (dest / "log.json").read_text()


def test_make_live_uses_the_scenario_operator_and_the_bottle_leads():
    m = make_live(build("cockpit_trap", operator=True))
    ops = live_ops(m)
    assert type(m) is Master  # the class is not swapped: the ops are registered on it
    assert ops.leading == "object"
    assert ops.operator_agent.name == "Operator" and ops.operator_agent.rate == 9
    assert [a.name for a in m.agents].count("Operator") == 1
    z = float(m.bb.object_pose.translation[2])
    m.submit(Change("target", [0.0, 0.0]))
    rec = m.tick()
    assert rec["changes"][0]["value"] == [0.0, 0.0, z]


def test_server_refuses_remote_host_without_flag():
    s = LiveSession.__new__(LiveSession)  # the check comes before anything is built
    with pytest.raises(LiveInputError, match="--allow-remote"):
        LiveServer(s, host="0.0.0.0")
    from manikin.cli import main

    assert main(["plan", "aircraft_trap", "--live", "--host", "0.0.0.0"]) == 2


def test_server_guards_and_messages(session):
    """In-process server: the page is served, a foreign Host header gets 403, a foreign Origin
    cannot open the websocket, a bad rate is answered with an error and the run goes on."""
    import tornado.httpclient
    from tornado.websocket import websocket_connect

    s = session
    s.reset()
    srv = LiveServer(s, port=0).start_in_thread()
    try:

        async def go():
            http = tornado.httpclient.AsyncHTTPClient()
            r = await http.fetch(srv.url)
            assert b"Master agent" in r.body
            r = await http.fetch(srv.url + "static/live.js")
            assert b"WebSocket" in r.body
            with pytest.raises(tornado.httpclient.HTTPClientError, match="403"):
                await http.fetch(srv.url, headers={"Host": "evil.example:80"})
            req = tornado.httpclient.HTTPRequest(
                f"ws://127.0.0.1:{srv.port}/ws", headers={"Origin": "http://evil.example"}
            )
            with pytest.raises(tornado.httpclient.HTTPClientError, match="403"):
                await websocket_connect(req)
            ws = await websocket_connect(f"ws://127.0.0.1:{srv.port}/ws")
            hello = json.loads(await ws.read_message())
            assert hello["type"] == "hello" and hello["outline"]["obstacles"]
            await ws.write_message(
                json.dumps({"op": "rate", "agent": "Visual", "value": "abc", "id": 7})
            )
            await ws.write_message(json.dumps({"op": "start", "id": 8}))
            replies, statuses = [], []
            while len(replies) < 2 or len(statuses) < 3:
                m = json.loads(await ws.read_message())
                (statuses if m["type"] == "status" else replies).append(m)
            assert replies[0]["type"] == "error" and replies[0]["id"] == 7
            assert "'abc'" in replies[0]["message"]
            assert replies[1] == {"type": "ack", "id": 8}
            t0 = time.monotonic()
            while statuses[-1]["tick"] < 3 and time.monotonic() - t0 < 60:
                statuses.append(json.loads(await ws.read_message()))
            assert statuses[-1]["tick"] >= 3  # the planner ticks on
            assert {a["name"] for a in statuses[-1]["agents"]} >= {"Repulsion", "Visual", "Cone"}
            ws.close()

        asyncio.run(go())
    finally:
        s.stop()
        srv.stop_thread()
    assert not srv._thread.is_alive()


# ------------------------------------------------------------------------------ processes
def _descendants(pid: int) -> set[int]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            kids.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(d))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_free(port: int) -> bool:
    """A new server can listen on the port (SO_REUSEADDR, as servers bind: connections of the
    ended server left in TIME_WAIT do not count; a listening socket does)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
        return True


@pytest.mark.parametrize("how", ["sigterm", "sigint", "quit"])
def test_live_command_ends_without_strays(how):
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "manikin.cli",
            "plan",
            "aircraft_trap",
            "--live",
            "--port",
            str(port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        first = proc.stdout.readline()
        assert first.startswith(f"live planner: http://127.0.0.1:{port}/"), (
            first + proc.stderr.read()
        )
        m = re.match(
            r"meshcat viewer: http://127\.0\.0\.1:(\d+)/static/ \(server pid (\d+)\)",
            proc.stdout.readline(),
        )
        assert m
        mport, mpid = int(m.group(1)), int(m.group(2))
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert b"Master agent" in r.read()
        kids = _descendants(proc.pid)
        assert mpid in kids and _alive(mpid)
        assert not _port_free(port) and not _port_free(mport)
        if how == "quit":
            from tornado.websocket import websocket_connect

            async def quit_():
                ws = await websocket_connect(f"ws://127.0.0.1:{port}/ws")
                await ws.write_message(json.dumps({"op": "quit", "id": 1}))
                await asyncio.sleep(0.5)

            asyncio.run(quit_())
        else:
            proc.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGINT)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids), [k for k in kids if _alive(k)]
    assert _port_free(port) and _port_free(mport)
