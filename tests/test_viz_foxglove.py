"""The Foxglove live stream: a real WebSocket client speaking the Foxglove protocol, and the MCAP copy."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import socket
import struct
from pathlib import Path

import numpy as np
import pytest

from swarm_fg.core.errors import InputError
from swarm_fg.core.events import Detection, GroundTruth, RobotInfo, RunConfig, Scan
from swarm_fg.io.log import LogWriter, read_log
from swarm_fg.core.live_update import LiveUpdate

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from swarm_fg.viz.foxglove_stream import SCENE_TOPIC, STATUS_TOPIC, FoxgloveSink, scene_to_foxglove  # noqa: E402
from swarm_fg.viz.scene import build_scene  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _scene_update_class(schema_bytes: bytes):
    """The SceneUpdate message class built from the channel's own FileDescriptorSet (as a client does)."""
    pytest.importorskip("google.protobuf")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_bytes)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def robot_poses(msg) -> dict[int, tuple[float, float, float, float]]:
    """robot id -> (t, x, y, theta) from the ``robot/<id>`` entities of a decoded SceneUpdate."""
    out = {}
    for e in msg.entities:
        if e.id.startswith("robot/"):
            a = e.arrows[0].pose
            out[int(e.id.split("/")[1])] = (e.timestamp.seconds + 1e-9 * e.timestamp.nanos,
                                            a.position.x, a.position.y, _yaw(a.orientation))
    return out


def synthetic_updates(n_robots: int = 3, n_updates: int = 30, seed: int = 0) -> tuple[RunConfig, list[LiveUpdate]]:
    """Robots on a circle, drifting; each update sees every other robot (exact detections)."""
    rng = np.random.default_rng(seed)
    cfg = RunConfig(robots=tuple(RobotInfo(10 + i) for i in range(n_robots)))
    out = []
    for k in range(n_updates):
        t = 0.5 + 0.25 * k
        poses = {}
        for i, rid in enumerate(cfg.robot_ids):
            a = 2 * math.pi * i / n_robots + 0.05 * k
            poses[rid] = np.array([0.5 * math.cos(a), 0.5 * math.sin(a), a + math.pi / 2])
        covs = {rid: np.diag(rng.uniform(1e-4, 4e-3, 3)) for rid in poses}
        dets = []
        for obs in poses:
            for tgt in poses:
                if obs != tgt:
                    d = poses[tgt][:2] - poses[obs][:2]
                    dets.append((obs, Detection(t, float(np.hypot(*d)), math.remainder(math.atan2(d[1], d[0]) - poses[obs][2], 2 * math.pi), tgt)))
        truth = {rid: GroundTruth(t, rid, *(p + [0.01, -0.01, 0.02])) for rid, p in poses.items()}
        out.append(LiveUpdate(t, poses, covs, tuple(dets), tuple(j % 5 == 0 for j in range(len(dets))), truth,
                              status={"latency_s": 0.002 + 1e-4 * k, "crc_errors": k // 10}))
    return cfg, out


async def _handshake(port: int):
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
    assert ws.subprotocol in SUBPROTOCOLS
    info = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert info["op"] == "serverInfo"
    channels = {}
    while set(channels) != {SCENE_TOPIC, STATUS_TOPIC}:
        m = json.loads(await asyncio.wait_for(ws.recv(), 5))
        if m["op"] == "advertise":
            channels.update({c["topic"]: c for c in m["channels"]})
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": 1, "channelId": channels[SCENE_TOPIC]["id"]}, {"id": 2, "channelId": channels[STATUS_TOPIC]["id"]}]}))
    return ws, channels


async def _receive(ws, until, timeout_s: float = 20.0) -> list[tuple[int, int, bytes]]:
    """Binary messageData frames (subscription id, log time ns, payload) until ``until(frames)``."""
    frames = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not until(frames):
        try:
            m = await asyncio.wait_for(ws.recv(), max(0.01, deadline - loop.time()))
        except (asyncio.TimeoutError, websockets.ConnectionClosed):
            break
        if isinstance(m, bytes):
            op, sub_id, t_ns = struct.unpack_from("<BIQ", m)
            assert op == 0x01  # messageData
            frames.append((sub_id, t_ns, m[13:]))
    return frames


def test_foxglove_client_receives_every_robot_pose(tmp_path):
    cfg, updates = synthetic_updates()
    sink = FoxgloveSink(cfg, port=0, wait_for_client_s=20.0, close_grace_s=0.2)
    assert sink.url.startswith("ws://127.0.0.1:")

    async def client():
        ws, channels = await _handshake(sink.port)
        scene_ch, status_ch = channels[SCENE_TOPIC], channels[STATUS_TOPIC]
        assert (scene_ch["encoding"], scene_ch["schemaName"], scene_ch["schemaEncoding"]) == ("protobuf", "foxglove.SceneUpdate", "protobuf")
        assert (status_ch["encoding"], status_ch["schemaName"]) == ("json", "swarm_fg.viz.Status")
        cls = _scene_update_class(base64.b64decode(scene_ch["schema"]))
        t_last = round(updates[-1].t * 1e9)
        frames = await _receive(ws, lambda fr: {s for s, t, _ in fr if t == t_last} == {1, 2})
        await ws.close()
        return cls, frames

    async def main():
        task = asyncio.create_task(client())
        while sink.clients_subscribed == 0 and not task.done():
            await asyncio.sleep(0.02)
        for u in updates:  # the tracker's side: on another thread, as the pipeline calls it
            await asyncio.to_thread(sink.on_update, u)
        return await task

    try:
        cls, frames = asyncio.run(main())
    finally:
        sink.close()
    by_time = {round(u.t * 1e9): u for u in updates}
    scenes = [(t, cls.FromString(p)) for s, t, p in frames if s == 1]
    statuses = [json.loads(p) for s, _, p in frames if s == 2]
    assert scenes and statuses
    seen = set()
    for t_ns, msg in scenes:
        poses = robot_poses(msg)
        if not poses:
            continue  # a deletion-only update
        u = by_time[t_ns]
        for rid, (t, x, y, th) in poses.items():
            assert t == pytest.approx(u.t)
            assert (x, y) == pytest.approx(tuple(u.poses[rid][:2]), abs=1e-9)
            assert math.remainder(th - u.poses[rid][2], 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
            seen.add(rid)
    assert seen == set(cfg.robot_ids)
    last = robot_poses(scenes[-1][1])
    assert set(last) == set(cfg.robot_ids)  # the final picture is complete
    assert statuses[-1]["robots_total"] == 3 and statuses[-1]["latency_ms"] == pytest.approx(1e3 * updates[-1].status["latency_s"])
    assert statuses[-1]["crc_errors"] == 2


def test_scene_message_draws_the_scene(tmp_path):
    from foxglove.messages import SceneUpdate

    cfg, updates = synthetic_updates(n_robots=4)
    scene = build_scene(updates[3], cfg)
    msg = _scene_update_class(SceneUpdate.get_schema().data).FromString(scene_to_foxglove(scene).encode())
    ents = {e.id: e for e in msg.entities}
    assert {f"robot/{r}" for r in cfg.robot_ids} | {f"cov/{r}" for r in cfg.robot_ids} | {f"truth/{r}" for r in cfg.robot_ids} | {"detections"} == set(ents)
    for g in scene.robots:
        e = ents[f"robot/{g.robot}"]
        assert e.frame_id == "world"
        body = e.cylinders[0]
        assert (body.pose.position.x, body.pose.position.y) == pytest.approx((g.x_m, g.y_m))
        assert body.size.x == pytest.approx(2 * g.radius_m)
        assert (body.color.r, body.color.g, body.color.b) == pytest.approx(g.color[:3])
        assert dict((kv.key, kv.value) for kv in e.metadata)["method"] == "isam2"
    for el in scene.ellipses:
        disc = ents[f"cov/{el.robot}"].cylinders[0]
        assert (disc.size.x, disc.size.y) == pytest.approx((2 * el.semi_major_m, 2 * el.semi_minor_m))
        assert _yaw(disc.pose.orientation) == pytest.approx(el.angle_rad)
    lines = ents["detections"].lines
    n_out = sum(r.outlier for r in scene.rays)
    assert sorted(len(li.points) for li in lines) == sorted([2 * n_out, 2 * (len(scene.rays) - n_out)])
    outlier_line = next(li for li in lines if len(li.points) == 2 * n_out)
    assert outlier_line.colors[0].r == pytest.approx(0.839, abs=1e-3)


def test_scene_and_status_are_recorded_in_the_mcap_log(tmp_path):
    from mcap.reader import make_reader

    cfg, updates = synthetic_updates(n_updates=12)
    path = tmp_path / "run.mcap"
    with LogWriter(path, cfg) as writer:
        decoder = {"crc_errors": 0, "resyncs": 0}
        sink = FoxgloveSink(cfg, port=0, log_writer=writer, threaded=False, status_source=lambda: decoder)
        for k, u in enumerate(updates):
            decoder.update(crc_errors=3 * k, resyncs=k)
            writer.write(Scan(u.t, cfg.robot_ids[0], ()))
            sink.on_update(u)
        sink.close()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
        assert topics[SCENE_TOPIC] == ("protobuf", "foxglove.SceneUpdate")
        assert topics[STATUS_TOPIC] == ("json", "swarm_fg.viz.Status")
        scenes, statuses = [], []
        for schema, channel, message in reader.iter_messages(topics=[SCENE_TOPIC, STATUS_TOPIC]):
            if channel.topic == SCENE_TOPIC:
                cls = _scene_update_class(schema.data)
                scenes.append((message.log_time, cls.FromString(message.data)))
            else:
                statuses.append(json.loads(message.data))
    assert len(scenes) == len(updates) == len(statuses)
    for (t_ns, msg), u in zip(scenes, updates):
        assert t_ns == round(u.t * 1e9)
        poses = robot_poses(msg)
        assert set(poses) == set(u.poses)
        for r, p in poses.items():
            assert p[1:3] == pytest.approx(tuple(u.poses[r][:2]))
    assert [s["update"] for s in statuses] == list(range(1, len(updates) + 1))
    assert [(s["crc_errors"], s["resyncs"]) for s in statuses] == [(3 * k, k) for k in range(len(updates))]
    assert [s["latency_ms"] for s in statuses] == pytest.approx([1e3 * u.status["latency_s"] for u in updates])
    log = read_log(path)  # our reader still reads the run, skipping the view channels
    assert len(log.scans) == len(updates)
    assert log.skipped_channels == {SCENE_TOPIC: len(updates), STATUS_TOPIC: len(updates)}


def test_a_robot_that_loses_its_pose_is_deleted(tmp_path):
    from mcap.reader import make_reader

    cfg, updates = synthetic_updates(n_updates=2)
    u = updates[1]
    path = tmp_path / "run.mcap"
    with LogWriter(path, cfg) as writer:
        sink = FoxgloveSink(cfg, port=0, log_writer=writer, threaded=False)
        sink.on_update(updates[0])
        sink.on_update(LiveUpdate(u.t, {r: p for r, p in u.poses.items() if r != 12}, {r: c for r, c in u.covs.items() if r != 12}))
        sink.close()
    with open(path, "rb") as f:
        msgs = [_scene_update_class(schema.data).FromString(m.data)
                for schema, _, m in make_reader(f).iter_messages(topics=[SCENE_TOPIC])]
    assert len(msgs) == 3 and not msgs[0].deletions and not msgs[1].entities
    assert {d.id for d in msgs[1].deletions} == {"robot/12", "cov/12", "truth/10", "truth/11", "truth/12"}
    assert set(robot_poses(msgs[2])) == {10, 11}


def test_busy_port_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(InputError, match=f"127.0.0.1:{port}"):
            FoxgloveSink(RunConfig(robots=(RobotInfo(1),)), port=port)


def _check_against_estimate(scenes, estimates, robot_ids) -> None:
    """Every robot pose received equals the estimate file's pose of that robot at that time."""
    est = {(round(e.t * 1e9), e.robot): e for e in estimates}
    seen = set()
    for t_ns, msg in scenes:
        for rid, (t, x, y, th) in robot_poses(msg).items():
            e = est[(t_ns, rid)]
            assert (x, y) == pytest.approx((e.x_m, e.y_m), abs=1e-9)
            assert math.remainder(th - e.theta_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
            seen.add(rid)
    assert seen == set(robot_ids)


def test_live_tracker_streams_its_estimate_to_a_foxglove_client(tmp_path):
    pytest.importorskip("gtsam")
    sim = pytest.importorskip("swarm_fg.sim")
    from swarm_fg.solvers.tracker import LiveTracker

    run = sim.simulate(sim.SimSettings(scenario="circle", robots=3, duration_s=12.0, seed=3))
    sink = FoxgloveSink(run.config, port=0, wait_for_client_s=20.0, close_grace_s=0.3)
    result = {}

    async def client():
        ws, channels = await _handshake(sink.port)
        cls = _scene_update_class(base64.b64decode(channels[SCENE_TOPIC]["schema"]))
        frames = await _receive(ws, lambda fr: False, timeout_s=20.0)  # until the server closes
        return cls, frames

    async def main():
        task = asyncio.create_task(client())
        while sink.clients_subscribed == 0 and not task.done():
            await asyncio.sleep(0.02)

        def track():
            tracker = LiveTracker(run.config, sinks=[sink])
            tracker.feed_all(run.events)
            result["estimate"] = tracker.finish()
            tracker.close()

        await asyncio.to_thread(track)
        return await task

    cls, frames = asyncio.run(main())
    estimate = result["estimate"]
    out = tmp_path / "est.mcap"
    with LogWriter(out, run.config) as w:
        w.write_all(estimate.to_pose_events())
    estimates = read_log(out).estimates["isam2"]
    scenes = [(t, cls.FromString(p)) for s, t, p in frames if s == 1]
    assert scenes
    _check_against_estimate(scenes, estimates, estimate.robot_ids)
    assert set(robot_poses(scenes[-1][1])) == set(estimate.robot_ids)
    assert round(max(e.t for e in estimates) * 1e9) == scenes[-1][0]  # the last update reached the client


def test_shipped_layout_matches_the_generator_and_uses_our_channels():
    from swarm_fg.viz.foxglove_stream import foxglove_layout

    shipped = Path(__file__).resolve().parents[1] / "foxglove" / "swarm_fg_layout.json"
    layout = json.loads(shipped.read_text())
    assert layout == json.loads(foxglove_layout()), "regenerate foxglove/swarm_fg_layout.json (see docs/live_view.md)"
    panels = []

    def walk(node):
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", ()):
            walk(item["content"])

    walk(layout["content"])
    by_type = {}
    for p in panels:
        by_type.setdefault(p["panelType"], []).append(p)
    (three_d,) = by_type["ThreeDee"]
    assert three_d["config"]["topics"] == {SCENE_TOPIC: {"visible": True}}
    plotted = {s["value"] for p in by_type["Plot"] for s in p["config"]["paths"]}
    assert {"/status.latency_ms", "/status.crc_errors", "/status.bytes_skipped"} <= plotted
    from swarm_fg.viz.foxglove_stream import STATUS_SCHEMA
    assert {v.split(".", 1)[1] for v in plotted} <= set(STATUS_SCHEMA["properties"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_track_cli_streams_to_a_foxglove_client_and_records_the_scene(tmp_path):
    """A real ``swarm-fg track --replay ... --foxglove`` process and a Foxglove-protocol client."""
    import shutil
    import subprocess
    import sys

    pytest.importorskip("gtsam")
    sim = pytest.importorskip("swarm_fg.sim")
    import importlib.util

    if importlib.util.find_spec("swarm_fg.cli.track") is None:
        pytest.skip("swarm-fg track is not built yet")
    from mcap.reader import make_reader

    from swarm_fg.io.log import write_log

    run = sim.simulate(sim.SimSettings(scenario="circle", robots=3, duration_s=6.0, seed=3))
    run_path, est_path = tmp_path / "run.mcap", tmp_path / "est.mcap"
    write_log(run_path, run.config, run.events)
    port = _free_port()
    exe = shutil.which("swarm-fg")
    cmd = [exe] if exe else [sys.executable, "-m", "swarm_fg.cli.main"]
    # --realtime paces the replay (6 s) so the client is subscribed before the first update
    proc = subprocess.Popen(cmd + ["track", "--replay", str(run_path), "--foxglove", "--port", str(port),
                                   "--out", str(est_path), "--realtime", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def client():
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 30.0
        while True:
            try:
                ws, channels = await _handshake(port)
                break
            except (OSError, websockets.InvalidHandshake, asyncio.TimeoutError):
                if loop.time() > deadline or proc.poll() is not None:
                    raise
                await asyncio.sleep(0.05)
        cls = _scene_update_class(base64.b64decode(channels[SCENE_TOPIC]["schema"]))
        frames = await _receive(ws, lambda fr: False, timeout_s=60.0)  # until track ends and closes
        return cls, frames

    try:
        cls, frames = asyncio.run(client())
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert lines[0] == f"foxglove: ws://127.0.0.1:{port} (open it in Foxglove: Open connection, Foxglove WebSocket)"
    assert lines[1].startswith("track: 3 robots")
    log = read_log(est_path)
    estimates = log.estimates["isam2"]
    scenes = [(t, cls.FromString(p)) for s, t, p in frames if s == 1]
    statuses = [json.loads(p) for s, _, p in frames if s == 2]
    assert scenes and statuses
    _check_against_estimate(scenes, estimates, run.config.robot_ids)
    assert scenes[-1][0] == round(max(e.t for e in estimates) * 1e9)  # the final update arrived
    assert statuses[-1]["robots_connected"] == 3 and statuses[-1]["latency_ms"] > 0
    # the estimate file also holds the view channels (Foxglove opens it), and read_log skips them
    with open(est_path, "rb") as f:
        summary = make_reader(f).get_summary()
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names[SCENE_TOPIC] == "foxglove.SceneUpdate" and names[STATUS_TOPIC] == "swarm_fg.viz.Status"
    assert log.skipped_channels[SCENE_TOPIC] >= len(scenes) and log.skipped_channels[STATUS_TOPIC] >= 1


def test_other_methods_appear_as_their_own_entities(tmp_path):
    from mcap.reader import make_reader

    cfg, updates = synthetic_updates(n_updates=2)
    ukf = LiveUpdate(updates[1].t, {r: p + [0.05, 0.0, 0.1] for r, p in updates[1].poses.items()}, method="ukf")
    path = tmp_path / "run.mcap"
    with LogWriter(path, cfg) as writer:
        sink = FoxgloveSink(cfg, port=0, log_writer=writer, threaded=False)
        sink.on_update(updates[0])  # the first method seen is the main one
        sink.on_update(ukf)
        sink.on_update(updates[1])
        sink.close()
    with open(path, "rb") as f:
        msgs = [_scene_update_class(schema.data).FromString(m.data)
                for schema, _, m in make_reader(f).iter_messages(topics=[SCENE_TOPIC])]
    ids = [{e.id for e in m.entities} for m in msgs]
    assert not any(i.startswith("ukf/") for i in ids[0])
    assert {f"ukf/{r}" for r in cfg.robot_ids} <= ids[1] and {f"ukf/{r}" for r in cfg.robot_ids} <= ids[-1]
    assert {f"robot/{r}" for r in cfg.robot_ids} <= ids[-1]
    # the ukf poses are a shifted copy, aligned onto the main estimate: drawn on top of it
    last = {e.id: e for e in msgs[-1].entities}
    for r in cfg.robot_ids:
        a, b = last[f"ukf/{r}"].arrows[0].pose.position, last[f"robot/{r}"].arrows[0].pose.position
        assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-9)
