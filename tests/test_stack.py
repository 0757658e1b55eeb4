"""RobotStack in-process: the whole stack on a SimBackend (rows written, the operator's go over TCP,
rows forwarded to the robot's database server and pulled from there by the basestation), and
perception-only on a HardwareBackend fed OS-1 packets over loopback."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("mujoco")

from arenas import drift  # noqa: E402
from minequad import topics
from minequad.backends.hardware.replay import send_paced  # noqa: E402
from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.db.channel import Channel  # noqa: E402
from minequad.db.config import DatabaseConfig  # noqa: E402
from minequad.db.keys import generate, load  # noqa: E402
from minequad.db.node import DatabaseNode  # noqa: E402
from minequad.db.store import Database  # noqa: E402
from minequad.errors import UserError  # noqa: E402
from minequad.exploration.state_machine import State  # noqa: E402
from minequad.operator import OperatorClient  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runconfig import RunConfig  # noqa: E402
from minequad.stack import loop  # noqa: E402
from minequad.stack.robot import artifact_node_class, needed_streams, sim_sensors  # noqa: E402
from minequad.stack.stack import RobotStack  # noqa: E402


def features(db: Database, table: str = "robot1") -> dict[str, int]:
    out: dict[str, int] = {}
    for r in db.list(table=table):
        out[r.feature] = out.get(r.feature, 0) + 1
    return out


def run_for(stack: RobotStack, seconds: float) -> None:
    loop.run(stack.executor, [stack.nodes], seconds, stack.cfg.stack.step_s, stop=threading.Event())


def ask(stack: RobotStack, client: OperatorClient, cmd: str, **args) -> dict:
    """One request, answered at the operator node's tick while the stack runs; the raw reply."""
    fut = client.submit(cmd, **args)
    deadline = time.monotonic() + 20.0
    while not fut.done():
        assert time.monotonic() < deadline, f"{cmd}: no reply"
        run_for(stack, 0.1)
    return fut.result(5.0)


def test_sim_stack_writes_rows_forwards_them_and_goes_on_the_operators_command(tmp_path):
    generate(["robot1", "basestation"], tmp_path / "keys")
    server = DatabaseNode(DatabaseConfig(node_id="robot1", path=str(tmp_path / "server" / "robot1.sqlite"),
                                         keys_dir=str(tmp_path / "keys" / "robot1"))).start()
    cfg = RunConfig.model_validate({
        "database": {"store": {"server": server.server.endpoint, "forward_rate_hz": 2.0}},
    })
    be = SimBackend(World(drift(), [RobotSpec("robot1", "kinematic", seed=2)]),
                    SimBackendConfig(seed=5).only(needed_streams(cfg)))
    stack = RobotStack(be, cfg, db_path=tmp_path / "stack.sqlite", keys_dir=tmp_path / "keys" / "robot1")
    try:
        assert stack.nodes.actuation and stack.nodes.sm is not None
        run_for(stack, 1.0)
        assert stack.nodes.sm.state is State.START  # no go of its own: it waits for the operator
        with OperatorClient(stack.operator.endpoint, None, timeout_s=10.0) as c:
            rep = ask(stack, c, "go", time_limit_s=120)
            assert rep["ok"] and rep["result"]["state"] == "EXPLORE", rep
            t_end = stack.backend.clock.now() + 15.0  # a keyframe finishes 3 m on (walking ~0.5 m/s)
            while not features(stack.db).get("keyframe") and stack.backend.clock.now() < t_end:
                run_for(stack, 0.5)
            tel = ask(stack, c, "status")["result"]
        assert tel["state"] == "EXPLORE" and tel["mode"] == "walk"
        assert tel["stack"]["actuation"]["available"] is True
        assert be.state("robot1").pose.position[0] > 1.0  # it walked down the drift
        rows = features(stack.db)
        assert rows.get("keyframe", 0) >= 1 and rows["status"] >= 5 and rows["mission"] >= 5, rows
        stack.flush()
        assert stack.forwarder.up and stack.forwarder.acked_seq == stack.db.max_seq
        # Everything the stack wrote is on the robot's database server, and travels on from there.
        assert features(server.db) == features(stack.db)
        keys, ring = load(tmp_path / "keys" / "basestation", "basestation")
        base = Database(None, "basestation")
        ch = Channel(base, "robot1", server.server.endpoint, keys, ring.public("robot1"))
        st = ch.sync()
        ch.close()
        assert st.completed and features(base) == features(stack.db)
    finally:
        stack.close()
        server.close()
    db = Database(tmp_path / "stack.sqlite", "robot1")  # reopened: every row verifies
    try:
        assert features(db) == features(base)
    finally:
        db.close()


def test_rows_wait_in_the_store_while_the_server_is_down(tmp_path):
    """The server comes up late: nothing is lost, it gets every row at the next try."""
    generate(["robot1"], tmp_path / "keys")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = RunConfig.model_validate({"mission": {"mapping": False}, "database": {
        "store": {"server": f"tcp://127.0.0.1:{port}", "retry_after_s": 0.5}}})
    be = SimBackend(World(drift(), [RobotSpec("robot1", "kinematic", seed=2)]),
                    SimBackendConfig(seed=5).only(needed_streams(cfg)))
    stack = RobotStack(be, cfg, db_path=tmp_path / "stack.sqlite", keys_dir=tmp_path / "keys" / "robot1")
    server = None
    try:
        run_for(stack, 2.0)
        assert stack.forwarder.up is False and stack.forwarder.acked_seq == 0 and len(stack.db) >= 2
        server = DatabaseNode(DatabaseConfig(
            node_id="robot1", path=str(tmp_path / "server.sqlite"),
            keys_dir=str(tmp_path / "keys" / "robot1"), server={"bind": f"tcp://127.0.0.1:{port}"})).start()
        run_for(stack, 1.0)
        assert stack.forwarder.up is True
        assert stack.forwarder.acked_seq == stack.db.max_seq and features(server.db) == features(stack.db)
    finally:
        stack.close()
        if server is not None:
            server.close()



def test_the_stack_pulls_its_teammates_news_back_from_its_server_for_exploration(tmp_path):
    """What the robot's database node synced in from a teammate (frontiers, trail) reaches the stack's
    store, and so its TeamLink; the teammate's keyframes (below the floor) stay on the server."""
    from minequad.db.translators import Translators
    from minequad.messages import FrontierSet, Trail

    generate(["robot1", "robot2", "basestation"], tmp_path / "keys")
    server = DatabaseNode(DatabaseConfig(node_id="robot1", path=str(tmp_path / "server.sqlite"),
                                         keys_dir=str(tmp_path / "keys" / "robot1"))).start()
    tr = Translators(DatabaseConfig().features)
    mate = Database(None, "robot2", signer=load(tmp_path / "keys" / "robot2", "robot2")[0].signer)
    fs = FrontierSet(1.0, np.array([3]), np.array([[5.0, 1.0]]), np.array([0.0]), ("open",), claim=3)
    tr.write(mate, fs)
    tr.write(mate, Trail(1.0, 0, np.array([[0.0, 0.0], [1.0, 0.0]])))
    mate.put("keyframe", b"a teammate's map", priority=50)
    assert server.db.insert(mate.list(), source="robot2")[0] == 3  # as the radio would bring them
    cfg = RunConfig.model_validate({"mission": {"mapping": False}, "database": {
        "store": {"server": server.server.endpoint, "forward_rate_hz": 2.0}}})
    be = SimBackend(World(drift(), [RobotSpec("robot1", "kinematic", seed=2)]),
                    SimBackendConfig(seed=5).only(needed_streams(cfg)))
    stack = RobotStack(be, cfg, db_path=tmp_path / "stack.sqlite", keys_dir=tmp_path / "keys" / "robot1")
    try:
        run_for(stack, 1.5)
        assert stack.forwarder.up and stack.forwarder.rows_pulled == 2
        assert features(stack.db, "robot2") == {"frontier": 1, "trail": 1}
        team = stack.nodes.exploration.team
        assert team is not None and team.frontiers == {}  # nothing read before the robot's go
        from minequad.exploration.frontiers import Coverage

        cov = Coverage()
        assert team.poll(cov) and [(m, c.tolist()) for m, c in team.claims()] == [("robot2", [5.0, 1.0])]
        assert len(cov.points("robot2")) == 2
        mate.put("keyframe", b"another map", priority=50)
        tr.write(mate, Trail(2.0, 0, np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])))
        server.db.insert(mate.list(), source="robot2")
        run_for(stack, 1.0)
        assert stack.forwarder.rows_pulled == 3
        assert features(stack.db, "robot2") == {"frontier": 1, "trail": 2}
        assert features(server.db, "robot1") == features(stack.db, "robot1")  # and the push goes on
    finally:
        stack.close()
        server.close()
        mate.close()


# ---------------------------------------------------------------- hardware: perception only
def ouster_feed(tmp_path, speed_mps: float = 2.0, duration_s: float = 5.0):
    """A ray-cast traverse of a rough tunnel as OS-1-32 packets, and the hardware config receiving it."""
    from minequad.backends.hardware import HardwareConfig
    from minequad.backends.hardware.ouster import parse_metadata
    from minequad.backends.hardware.replay import imu_packet, metadata_doc, scan_to_packets
    from minequad.mapping import synthetic as sy
    from minequad.sensors.lidar import LidarConfig

    cl = np.array([[0.0, 0, 0], [30, 0, 0]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=5))
    lidar = LidarConfig(beams=32, columns=512)
    frames = list(sy.simulate(sy.Traverse(cl, speed_mps), caster, refl, duration_s, lidar=lidar, seed=1))
    doc = metadata_doc(frames[0].scan.elevations, 512, 10)
    (tmp_path / "os1.json").write_text(json.dumps(doc))
    meta = parse_metadata(doc)
    cfg = HardwareConfig(missing_streams="warn")
    cfg.hc05.enabled = cfg.zed.enabled = cfg.mainboard.enabled = False
    o = cfg.ouster
    o.metadata, o.bind, o.lidar_port, o.imu_port = tmp_path / "os1.json", "127.0.0.1", 0, 0
    events = []
    for k, fr in enumerate(frames):
        stamps = np.rint(fr.scan.column_stamps * 1e9).astype(np.int64)
        for i, pkt in enumerate(scan_to_packets(fr.scan, meta, k, stamps)):
            events.append((float(fr.scan.column_stamps[16 * i + 15]), 1, "lidar", pkt))
        for x in fr.imu:
            events.append((x.stamp, 0, "imu", imu_packet(int(round(x.stamp * 1e9)), x.angular_velocity,
                                                          x.linear_acceleration)))
    events.sort(key=lambda e: (e[0], e[1]))
    return cfg, events


def play(events, drv, halt: threading.Event) -> threading.Thread:
    """Send the (time, order, kind, packet) events to the driver's ports at the sensor's own pace."""
    packets = [(t, kind, pkt) for t, _, kind, pkt in events]
    th = threading.Thread(target=send_paced, args=(packets, "127.0.0.1", drv.lidar_port, drv.imu_port),
                          kwargs={"stop": halt}, daemon=True)
    th.start()
    return th


def test_hardware_stack_runs_perception_only(tmp_path, caplog):
    from minequad.backends.hardware import HardwareBackend

    hw, events = ouster_feed(tmp_path)
    be = HardwareBackend(hw, wait=False)
    stack = RobotStack(be, RunConfig(), db_path=tmp_path / "stack.sqlite")
    poses = []
    stack.bus.subscribe(topics.MAP_POSE.of("robot1"), poses.append)
    halt = threading.Event()
    th = play(events, be.drivers["ouster"], halt)
    try:
        r = stack.nodes
        assert not r.actuation and r.sm is None and r.mapper is not None
        assert "mainboard" in r.capabilities.actuation_reason
        be.wait_ready()
        with OperatorClient(stack.operator.endpoint, None, timeout_s=5.0) as c:
            deadline = time.monotonic() + 20.0
            while features(stack.db).get("keyframe", 0) < 2 and time.monotonic() < deadline:
                run_for(stack, 0.5)  # wall time: the backend waits for it
            rep = ask(stack, c, "go")
            assert not rep["ok"] and "perception only" in rep["error"]["message"], rep
            tel = ask(stack, c, "status")["result"]
        assert tel["state"] == "PERCEPTION_ONLY" and "mainboard" in tel["label"]
        assert tel["stack"]["actuation"] == {"available": False, "reason": r.capabilities.actuation_reason}
        assert "mode" not in tel and tel["pose"]["position"][0] > 1.0  # the mapper's pose: moved along
    finally:
        halt.set()
        th.join()
        stack.close()
    assert len(poses) >= 20
    x = [p.position[0] for p in poses]
    assert x[-1] > 2.0 and np.all(np.diff(x) > -0.2)  # it follows the traverse forward
    db = Database(tmp_path / "stack.sqlite", "robot1")
    try:
        rows = features(db)
        assert rows.get("keyframe", 0) >= 2 and rows["mission"] >= 2 and "status" not in rows, rows
        ms = stack.nodes.translators.read(db.latest("robot1", "mission"))
        assert ms.state == "PERCEPTION_ONLY" and "mainboard" in ms.label and ms.keyframes >= 2
    finally:
        db.close()
    assert not [r for r in caplog.records if r.levelname in ("ERROR", "CRITICAL") or r.exc_info]


def test_artifact_detection_is_attached_only_when_it_can_run(tmp_path, monkeypatch):
    import sys

    from minequad.runconfig import load_run_config

    assert artifact_node_class(RunConfig())[1] == "artifacts: off (artifacts.enabled: false)"
    cfg = RunConfig.model_validate({"artifacts": {"enabled": True,
                                                  "segmenter": {"checkpoint": str(tmp_path / "none.pt")}}})
    node, note = artifact_node_class(cfg)
    assert node is None and note == f"artifacts: off (no segmentation checkpoint at {tmp_path / 'none.pt'})"
    with pytest.raises(UserError, match=r"artifacts.segmenter.nonsense: Extra inputs"):
        load_run_config("stack", None, ["artifacts.segmenter.nonsense=1"])
    node, note = artifact_node_class(RunConfig(artifacts=True))
    assert node is not None and note.startswith("artifacts: on")
    monkeypatch.setitem(sys.modules, "minequad.artifacts.node", None)  # the package cannot be imported
    node, note = artifact_node_class(RunConfig(artifacts=True))
    assert node is None and note.startswith("artifacts: off (minequad.artifacts cannot be imported")


def test_a_run_with_artifacts_matches_stereo_at_the_network_size():
    assert not sim_sensors(RunConfig()).stereo.enabled  # nothing reads it
    on = sim_sensors(RunConfig(artifacts=True))
    assert on.stereo.enabled and on.stereo.depth_size == RunConfig().artifacts.segmenter.size
    full = RunConfig.model_validate({"artifacts": True, "sim": {"stereo": {"depth_size": [672, 376]}}})
    assert sim_sensors(full).stereo.depth_size == (672, 376)  # the user's choice stands
    assert on.thermal.enabled  # the RGB + IR model reads the Boson
    # a robot without one: the Boson switched off stays off (the node runs its RGB-only model)
    assert not sim_sensors(RunConfig.model_validate({"artifacts": True,
                                                     "sim": {"thermal": {"enabled": False}}})
                           ).thermal.enabled
    # what the stack cannot run without is switched on whatever the file says
    assert sim_sensors(RunConfig.model_validate({"sim": {"lidar": {"enabled": False}}})).lidar.enabled


def test_the_robots_launch_config_runs_a_valid_stack_command():
    """configs/launch.yaml's `stack` argv parses (every option exists) and names the hardware backend."""
    from pathlib import Path

    from typer.testing import CliRunner

    from minequad.config import load_config
    from minequad.launch import LaunchConfig
    from minequad.stack.cli import app

    cfg = load_config(LaunchConfig, Path(__file__).parents[1] / "configs" / "launch.yaml")
    spec = {s.name: s for s in cfg.subsystems}
    argv = [a.replace("{robot}", cfg.robot) for a in spec["stack"].command]
    assert argv[:3] == ["minequad", "stack", "run"] and argv[argv.index("--backend") + 1] == "hardware"
    assert spec["stack"].check.tcp_port == int(argv[argv.index("--operator-bind") + 1].rsplit(":", 1)[1])
    db_bind = [a for a in spec["database"].command if a.startswith("server.bind=")][0]
    assert db_bind.rsplit(":", 1)[1] == argv[argv.index("--db-server") + 1].rsplit(":", 1)[1]
    r = CliRunner().invoke(app, [*argv[2:], "--help"])
    assert r.exit_code == 0, r.output
