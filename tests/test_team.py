"""minequad.team: writers, the deployment pattern, a short team run with real database nodes on
loopback (fast: flat terrain; slow: the `small` mine preset), and the CLI's one-line errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from minequad import topics
from minequad.db.config import DatabaseConfig
from minequad.db.store import Database
from minequad.db.translators import Translators
from minequad.db.writers import MapWriter, ReportWriter
from minequad.exploration import groundtruth as gt
from minequad.geometry import pose_to_matrix
from minequad.mapping import export
from minequad.mapping.posegraph import PoseGraph
from minequad.messages import ArtifactReport, BluetoothReport, Keyframe, MissionStatus, Pose
from minequad.runconfig import RobotDeployment, RunConfig, TeamSection
from minequad.runtime import Bus
from minequad.team import mission as tm

RNG = np.random.default_rng(7)


def _pose(x, y, yaw):
    return Pose.from_xy_yaw(x, y, yaw)


def test_map_and_report_writers_rows_decode_back():
    db = Database(None, "robot1")
    tr = Translators(DatabaseConfig().features)
    bus = Bus()
    mw = MapWriter(bus, "robot1", db, tr, period_s=5.0)
    ReportWriter(bus, "robot1", db, tr)  # the bus holds it
    depth = RNG.uniform(0.5, 40.0, (64, 1024))
    depth[RNG.random(depth.shape) < 0.1] = 0.0
    png = export.depth_to_png(depth, 1, 2)
    el, az = np.linspace(0.29, -0.29, 64), np.pi - 2 * np.pi * np.arange(1024) / 1024
    kf_msg = Keyframe(3, 12.5, _pose(1.0, 2.0, 0.3), png, 1, 2, el, az)
    bus.publish(topics.MAP_KEYFRAME.of("robot1"), kf_msg)
    g = PoseGraph()
    for i in range(3):
        g.add_node(
            i,
            pose_to_matrix(np.array([3.0 * i, 0.5 * i, 0.0]), np.array([1.0, 0, 0, 0])),
            2.0 * i,
            fixed=i == 0,
        )
    g.add_edge(0, 1, np.eye(4), np.eye(6) * 1e-2, "icp")
    g.add_edge(1, 2, np.eye(4), np.eye(6) * 1e-2, "odom")
    graph = export.pose_graph_message(g, "robot1", 19.0)
    with pytest.raises(TypeError, match="PoseGraph"):  # the wire bytes are no Bus message
        bus.publish(topics.MAP_POSE_GRAPH.of("robot1"), export.pose_graph_to_bytes(g, "robot1"))
    bus.publish(topics.MAP_POSE_GRAPH.of("robot1"), graph)
    mw.tick(20.0)
    mw.tick(25.0)  # unchanged graph: no second row
    rep = ArtifactReport("robot1/a1", "backpack", np.array([1.0, -0.5, 0.2]), 13.0, 0.8, keyframe=3)
    bt = BluetoothReport(14.0, "00:11:22:33:44:55", -61.0, _pose(4.0, 1.0, 0.0), "phone")
    bus.publish(topics.ARTIFACT_REPORT.of("robot1"), rep)
    bus.publish(topics.ARTIFACT_BLUETOOTH.of("robot1"), bt)

    kf = tr.read(db.latest("robot1", "keyframe", "3"))
    assert kf.id == 3 and kf.stamp == 12.5 and np.allclose(kf.pose.position, [1.0, 2.0, 0.0])
    assert (kf.row_step, kf.col_step) == (1, 2)
    assert np.array_equal(kf.elevations, el) and np.allclose(kf.azimuths, az, atol=1e-12, rtol=0)
    assert np.array_equal(export.png_to_raw(kf.png), export.png_to_raw(png))  # the depth, losslessly
    assert np.allclose(
        export.png_to_depth(kf.png),
        np.rint(depth[:, ::2] / export.DEPTH_UNIT_M) * export.DEPTH_UNIT_M,
        atol=1e-6,
    )
    assert db.head("robot1", "pose_graph") == 1 and mw.pose_graphs == 1
    pg = tr.read(db.latest("robot1", "pose_graph"))
    _, nodes, edges = export.read_pose_graph(export.pose_graph_to_bytes(g, "robot1"))
    assert list(pg.node_ids) == sorted(nodes) and pg.stamp == 20.0  # stamped when written
    for i, p in zip(pg.node_ids, pg.poses, strict=True):
        assert np.allclose(pose_to_matrix(p[:3], p[3:]), nodes[int(i)][1], atol=1e-6)
    assert sorted(map(tuple, pg.edges.tolist())) == sorted((i, j) for i, j, _ in edges)
    assert sorted(zip(map(tuple, pg.edges.tolist()), pg.kinds, strict=True)) == sorted(
        ((i, j), k) for i, j, k in edges
    ) and set(pg.kinds) == {"icp", "odom"}
    a = tr.read(db.latest("robot1", "artifact", "robot1/a1"))
    assert a.type == "backpack" and a.keyframe == 3 and np.allclose(a.position, rep.position)
    b = tr.read(db.latest("robot1", "bluetooth", bt.mac))
    assert b.rssi_dbm == -61.0 and np.allclose(b.pose.position, [4.0, 1.0, 0.0])
    ms = MissionStatus(3.0, "EXPLORE", "EXPLORE", 2.0, 60.0, ["R"], ["L"], 4)
    assert tr.read(tr.write(db, ms, "mission")) == ms


def test_walked_counts_each_drift_once_for_robots_that_follow_each_other():
    import networkx as nx

    g = nx.Graph()
    g.add_edge(1, 2, polyline=[[0.0, 0, 0], [20.0, 0, 0]])
    g.add_edge(2, 3, polyline=[[20.0, 0, 0], [20.0, 30.0, 0]])
    g.add_edge(2, 4, polyline=[[20.0, 0, 0], [20.0, -30.0, 0]])
    down = np.column_stack([np.linspace(0, 20, 41), np.zeros(41), np.zeros(41)])
    left = np.column_stack([np.full(31, 20.0), np.linspace(0, 30, 31), np.zeros(31)])
    right = left * [1, -1, 1]
    same, each = gt.walked(g, [down, down, down])
    assert same == each[0] and sum(each) == 3 * same  # three robots, one drift
    apart, each = gt.walked(g, [np.vstack([down, left]), np.vstack([down, right])])
    assert apart > same + 50 and apart < sum(each)


def test_deployments_continue_the_pattern():
    cfg = RunConfig(team=TeamSection(robots=[
        RobotDeployment(start_delay_s=0, time_limit_s=200, turns=["L"]),
        RobotDeployment(start_delay_s=20, time_limit_s=170, turns=["R"]),
    ]))
    d = tm.deployments(cfg, 4)
    assert [x.start_delay_s for x in d] == [0, 20, 40, 60]
    assert [x.time_limit_s for x in d] == [200, 170, 140, 110]
    assert d[2].turns == [] and d[1].turns == ["R"]
    assert len(tm.deployments(RunConfig(), 1)) == 1


def test_two_robots_on_flat_ground_sync_to_the_basestation_and_acks_come_back(tmp_path):

    from minequad.darpa.post import CommandPost
    from minequad.darpa.server import serve

    # a command post elsewhere (--darpa URL), with the one artifact the test reports
    post = CommandPost([("drill", [4.5, 1.0, 0.5])], budget=3, duration_s=None)
    server = serve(post, "s3cret")
    (tmp_path / "token").write_text("s3cret\n")
    cfg = RunConfig.model_validate({
        "team": {"robots": [{"time_limit_s": 30, "turns": ["L"]},
                            {"start_delay_s": 1.0, "time_limit_s": 20}]},
        "sim": {"seed": 3},
        "operator": True,
        "basestation": {"refresh_s": 2.0,
                        "command_post": {"url": server.url, "token_file": str(tmp_path / "token")}},
    })
    team = tm.build(None, cfg, tmp_path / "run", 2, terrain="flat")  # workers=0: the robots' nodes are here
    try:
        tm.run(team, 3.0)
        rep = ArtifactReport("robot1/a1", "drill", np.array([4.0, 1.0, 0.5]), 3.0, 0.9, keyframe=-1,
                             evidence={"detections": 3.0})
        team.robot("robot1").nodes.bus.publish(topics.ARTIFACT_REPORT.of("robot1"), rep)
        tm.run(team, 3.0)
        assert team.robots[1].nodes.sm.started == pytest.approx(cfg.mission.go_at_s + 1.0)
        base = team.base_db.db
        snap = team.base.snapshot
        for r in team.robots:
            assert base.list(table=r.name, feature="status"), r.name  # statuses arrived
            assert len(base.list(table=r.name, feature="keyframe")) >= 1, r.name
            st = base.latest(r.name, "status")
            assert st.stamp <= 6.0
        assert snap.robots["robot1"].mission.state == "EXPLORE"
        art = base.latest("robot1", "artifact", "robot1/a1")
        assert art is not None and base.is_acked(art.hash)  # the basestation showed it and acked
        placed = snap.robots["robot1"].artifacts[0]
        assert np.allclose(placed.position, [4.0, 1.0, 0.5])
        # the ack travelled back over the radio to the robot that reported it
        assert team.robot("robot1").nodes.db.is_acked(art.hash)
        # the basestation reported it to the command post, once, and it scored
        assert post.reports == 1 and post.score == 1 and team.base.reports.score == 1
        d = tm.darpa_report(team)
        assert (d["score"], d["reports_submitted"], d["budget"], d["precision"]) == (1, 1, 3, 1.0)
        # the robots relay each other's tables
        assert team.robot("robot2").nodes.db.list(table="robot1", feature="status")
        # the operator link of each robot is served (TCP, loopback) and reaches its state machine
        from minequad.operator.client import OperatorClient

        with OperatorClient(team.robot("robot2").nodes.operator.endpoint, timeout_s=10.0) as c:
            fut = c.submit("set_time_limit", time_limit_s=15.0)
            for _ in range(20):
                if fut.done():
                    break
                tm.run(team, 0.5)
            rep = fut.result(timeout=1.0)
            assert rep["ok"] and rep["result"]["applied"] and rep["result"]["state"] == "EXPLORE"
        assert team.robot("robot2").nodes.sm.time_limit == 15.0
        assert post.reports == 1  # refreshes since found nothing new to spend a report on
        # trails and frontier sets travel like any other row: the basestation shows them, and a
        # teammate reads the other's walked ground into its own coverage (and so avoids it)
        tm.run(team, 3.0)
        for r in team.robots:
            assert base.list(table=r.name, feature="trail") and base.latest(r.name, "frontier"), r.name
        assert len(team.base.snapshot.robots["robot1"].trail) >= 1  # (open ground: no tunnel to walk)
        mate = team.robot("robot2").nodes.exploration
        assert len(mate.coverage.points("robot1")) >= 1 and "robot1" in mate.team.frontiers
    finally:
        team.close()
        server.close()


def _cli(*args, timeout=120):
    env = {**os.environ, "COLUMNS": "400"}
    return subprocess.run(
        [sys.executable, "-m", "minequad.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--robots", "3", "--turns", "L;R"], "--turns 'L;R': 2 specifications for 3 robots"),
        (["--robots", "2", "--turns", "L;Q"], "--turns: robot 2: --turns: item 1 'Q' is not L or R"),
        (
            ["--robots", "2", "--time-limits", "100"],
            "--time-limits '100': expected 2 comma-separated numbers",
        ),
        (["--robots", "2", "--time-limits", "100,0"], "--time-limits: robot 2: 0 must be positive"),
        (["--set", "database.network.sync_rate_hz=-1"], "database.network.sync_rate_hz"),
        (["--workers", "-1"], "--workers: 0 (one process) or more, got -1"),
        (["--workers", "2", "--ray", "local"], "--workers and --ray: choose one"),
        (["--darpa", "http://127.0.0.1:9"], "--darpa and --darpa-token-file go together"),
        (["--set", "basestation.reports.merge_m=-1"], "basestation.reports.merge_m"),
        (["--set", "basestation.reports.policy=all"], "basestation.reports.policy"),
    ],
)
def test_team_cli_bad_input_is_one_line(tmp_path, extra, message):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "mine.json").write_text("{}")
    r = _cli("team", "--mine", str(tmp_path / "mine"), "--out", str(tmp_path / "run"), *extra)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_team_cli_refuses_an_earlier_runs_directory(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "mine.json").write_text("{}")
    (tmp_path / "run" / "db").mkdir(parents=True)
    (tmp_path / "run" / "db" / "basestation.sqlite").write_bytes(b"keep me")
    r = _cli("team", "--mine", str(tmp_path / "mine"), "--out", str(tmp_path / "run"))
    assert r.returncode == 2 and "exists (an earlier run)" in r.stderr
    assert (tmp_path / "run" / "db" / "basestation.sqlite").read_bytes() == b"keep me"


@pytest.fixture(scope="module")
def small_mine(tmp_path_factory):
    d = tmp_path_factory.mktemp("small") / "mine"
    r = _cli("mine", "generate", "--preset", "small", "--out", str(d), timeout=300)
    assert r.returncode == 0, r.stderr
    return d


@pytest.mark.slow
def test_two_robots_in_the_small_mine_deliver_keyframes_and_status(small_mine, tmp_path):
    out = tmp_path / "run"
    r = _cli(
        "team",
        "--mine",
        str(small_mine),
        "--robots",
        "2",
        "--duration",
        "16",
        "--turns",
        "L;R",
        "--time-limits",
        "60,50",
        "--start-delays",
        "0,3",
        "--out",
        str(out),
        "--rrd",
        str(out / "team.rrd"),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    for name in ("robot1", "robot2"):
        rb = rep["robots"][name]
        assert rb["at_basestation"]["keyframe"]["rows"] >= 1, name
        assert rb["at_basestation"]["status"]["rows"] >= 5, name
        assert rb["distance_m"] > 2.0 and rb["falls"] == 0
    assert rep["robots"]["robot2"]["go_at_s"] == pytest.approx(4.0)
    assert rep["explored_union_m"] >= max(rb["explored_length_m"] for rb in rep["robots"].values())
    assert (out / "team.rrd").stat().st_size > 10_000
    # the basestation renders the same database again, from the command line
    r = _cli(
        "basestation", "--db", str(out / "db"), "--mine", str(small_mine), "--rrd", str(tmp_path / "b.rrd")
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert (
        summary["robots"]["robot1"]["keyframes"]
        == rep["robots"]["robot1"]["at_basestation"]["keyframe"]["rows"]
    )


def test_shipped_configs_are_the_defaults():
    """configs/team.yaml, stack.yaml and the section files they are laid over change nothing but the
    artifact detection both profiles switch on (the mission is run with every sensor and the detector)."""
    from minequad.runconfig import load_run_config

    assert load_run_config("explore") == RunConfig()
    for profile in ("team", "stack"):
        cfg = load_run_config(profile)
        assert cfg.artifacts.enabled, profile
        assert cfg.model_copy(update={"artifacts": RunConfig().artifacts}) == RunConfig(), profile


def test_network_syncs_only_over_good_links_and_relays_through_a_teammate(tmp_path):
    from minequad.db.config import NetworkConfig
    from minequad.db.keys import generate, load
    from minequad.db.node import DatabaseNode
    from minequad.messages import LinkQuality
    from minequad.team.network import node_config, peers_of

    names, cfg = ["robot1", "robot2", "basestation"], NetworkConfig()
    generate(names, tmp_path / "keys")
    nodes = {n: DatabaseNode(node_config(n, tmp_path, cfg), *load(tmp_path / "keys" / n, n)).start()
             for n in names}
    for n, node in nodes.items():
        for p in peers_of(n, names[:2], cfg):
            node.add_peer(p, nodes[p].server.endpoint)
    try:
        base, r1, r2 = nodes["basestation"], nodes["robot1"], nodes["robot2"]
        rs = Translators(DatabaseConfig().features)
        row = rs.write(r1.db, ArtifactReport("robot1/a1", "survivor", np.zeros(3), 1.0), "artifact")

        def links(t, up):  # what the radio says, from both ends of each pair
            for a, b in (("robot1", "basestation"), ("robot1", "robot2"), ("robot2", "basestation")):
                good = (a, b) in up
                for x, y in ((a, b), (b, a)):
                    nodes[x].on_link(LinkQuality(t, y, good, -60.0 if good else -120.0, 2e7 if good else 0.0))

        def tick(t):
            for n in ("robot1", "robot2", "basestation"):
                nodes[n].tick(t)

        # robot1 is out of the basestation's range but in robot2's; robot2 reaches the basestation
        for t in range(4):
            links(float(t), {("robot1", "robot2"), ("robot2", "basestation")})
            tick(float(t))
        assert r2.db.get(row.hash) is not None  # robot2 pulled robot1's table ...
        tick(4.0)
        assert base.db.get(row.hash) is not None  # ... and carried it home
        assert base.channels["robot1"].totals.requests == 0  # never tried the dead link
        assert base.db.peer_since("robot1") == 0
    finally:
        for node in nodes.values():
            node.close()


def test_a_set_sensor_key_reaches_the_simulation_and_the_basestation_places_points_with_it(tmp_path):
    """`--set sim.lidar.*` changes what the robots' LiDAR measures; the keyframes carry those beam angles
    through the databases and the basestation's cloud is built from them, not from a default OS-1."""
    from minequad.runconfig import load_run_config

    cfg = load_run_config("team", None, [
        "sim.lidar.columns=512", "sim.lidar.beams=48", "sim.lidar.vertical_fov_deg=40",
        "team.robots=[{time_limit_s: 30}]", "basestation.refresh_s=2.0", "mission.go_at_s=0.5",
    ])
    team = tm.build(None, cfg, tmp_path, 1, terrain="flat")
    scans = []
    team.robot("robot1").nodes.backend.subscribe("robot1", "lidar", scans.append)
    try:
        for _ in range(30):  # a keyframe finishes ~3 m on, and reaches the basestation a sync later
            tm.run(team, 1.0)
            snap = team.base.snapshot
            if snap is not None and snap.robots.get("robot1") and snap.robots["robot1"].keyframes:
                break
        assert scans[-1].ranges.shape == (48, 512)
        view = team.base.snapshot.robots["robot1"]
        kf = next(iter(view.keyframes.values()))
        assert kf.elevations is not None and len(kf.elevations) == 48 and len(kf.azimuths) == 512
        assert np.allclose(kf.elevations, scans[-1].elevations)
        assert np.allclose(kf.azimuths, scans[-1].azimuths)
        pts = team.base.base.cloud(view, thin=False)
        assert len(pts) > 1000
        # flat ground: every return lies on z = 0 (with the OS-1 64 x 1024 angles they would not)
        assert np.percentile(np.abs(pts[:, 2]), 95) < 0.1, np.percentile(np.abs(pts[:, 2]), [50, 95])
    finally:
        team.close()


@pytest.mark.slow
def test_team_cli_writes_every_section_of_the_config_it_ran_with(small_mine, tmp_path):
    import yaml

    out = tmp_path / "run"
    r = _cli("team", "--mine", str(small_mine), "--robots", "1", "--duration", "3", "--out", str(out),
             "--set", "sim.lidar.columns=512", "--set", "artifacts=false", timeout=600)
    assert r.returncode == 0, r.stderr
    written = yaml.safe_load((out / "config.yaml").read_text())
    assert set(written) == set(RunConfig.model_fields)  # sim, robot, mission, artifacts, database, ...
    assert written["sim"]["lidar"]["columns"] == 512 and written["team"]["robots"][0]["time_limit_s"] == 240
    assert RunConfig.model_validate(written).sim.lidar.columns == 512  # it reads back as it ran


def _team_cfg():
    return RunConfig.model_validate({
        "team": {"robots": [{"time_limit_s": 30, "turns": ["L"]},
                            {"start_delay_s": 1.0, "time_limit_s": 20}]},
        "sim": {"seed": 3},
        "basestation": {"refresh_s": 2.0},
    })


def _team_run(out, workers):
    """Two robots on flat ground for 6 s: the basestation's summary and every store's fingerprint."""
    from minequad.db.store import Database

    cfg = _team_cfg()
    team = tm.build(None, cfg, out, 2, workers=workers, terrain="flat")
    try:
        tm.run(team, 6.0)
        summary = team.base.snapshot.summary()
        assert team.workers == workers
    finally:
        team.close()
    prints = {}
    for n in ("robot1", "robot2", "basestation"):
        db = Database(out / "db" / f"{n}.sqlite", n)
        prints[n] = (len(db), db.fingerprint())
        db.close()
    return summary, prints


def test_robot_workers_in_their_own_processes_give_the_run_of_one_process(tmp_path):
    """Lockstep: the same frames, commands and database syncs whether the robots run in this process
    one after the other or in two worker processes at once: the same rows in every store."""
    one, one_db = _team_run(tmp_path / "one", 0)
    two, two_db = _team_run(tmp_path / "two", 2)
    assert one_db == two_db
    assert one == two
    assert one["robots"]["robot1"]["keyframes"] >= 2 and one_db["basestation"][0] > 20  # it did something


@pytest.mark.slow
def test_robot_workers_as_ray_actors_give_the_same_run(tmp_path):
    """`--ray local`: the robots as actors on a Ray instance started here; the same rows as one process."""
    ray = pytest.importorskip("ray")
    from minequad.db.store import Database

    cfg = _team_cfg()
    try:
        team = tm.build(None, cfg, tmp_path / "ray", 2, ray="local", terrain="flat")
        try:
            assert team.workers == 2 and type(team.hosts[0]).__name__ == "RayActor"
            tm.run(team, 6.0)
            summary = team.base.snapshot.summary()
        finally:
            team.close()
    finally:
        ray.shutdown()
    prints = {}
    for n in ("robot1", "robot2", "basestation"):
        db = Database(tmp_path / "ray" / "db" / f"{n}.sqlite", n)
        prints[n] = (len(db), db.fingerprint())
        db.close()
    one, one_db = _team_run(tmp_path / "one", 0)
    assert prints == one_db and summary == one


@pytest.mark.slow
def test_an_interrupted_team_run_writes_its_report_and_leaves_its_databases_whole(small_mine, tmp_path):
    """Ctrl-C (SIGINT) ends the run at the end of the step: the report is written, saying when, and every
    store opens with the rows it had."""
    import signal
    import time

    from minequad.db.store import Database

    out = tmp_path / "run"
    env = {**os.environ, "COLUMNS": "200"}
    p = subprocess.Popen([sys.executable, "-m", "minequad.cli", "team", "--mine", str(small_mine), "--robots",
                          "2", "--duration", "600", "--out", str(out), "--set", "artifacts=false"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 300
        # wait until the basestation holds some rows (in its WAL): the run is under way
        wal = out / "db" / "basestation.sqlite-wal"
        while time.monotonic() < deadline and p.poll() is None:
            if wal.exists() and wal.stat().st_size > 50_000:
                break
            time.sleep(0.5)
        assert p.poll() is None, p.stderr.read()
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "interrupted" in err
    rep = json.loads((out / "report.json").read_text())
    assert 0 < rep["interrupted_at_s"] == rep["sim_s"] < 600
    for name in ("robot1", "robot2", "basestation"):
        store = Database(out / "db" / f"{name}.sqlite", name)
        assert len(store) > 0, name
        store.close()
    assert rep["robots"]["robot1"]["written"]["status"] >= 1


def test_lockstep_a_robot_sees_the_worlds_frames_and_its_commands_act_from_the_next_step():
    """The world steps the physics; a robot's MirrorBackend shows the frames it asked for (its IMU's
    instants among them) and collects its twist, which the world applies from the next step on."""
    from minequad.messages import Mode, Twist
    from minequad.stack.robot import sim_backend
    from minequad.team.lockstep import MirrorBackend, WorldStepper

    cfg = RunConfig()
    world = WorldStepper(sim_backend(cfg, ["robot1"], terrain="flat", streams=["link"], sensors_for=[]))
    mirror = sim_backend(cfg, ["robot1"], terrain="flat", streams=["imu"], cls=MirrorBackend,
                         sensors_for=["robot1"])
    imu = []
    mirror.subscribe("robot1", "imu", imu.append)
    try:
        times = mirror.requested(0.02)
        assert 0.02 in times and all(0.0 <= t <= 0.02 + 1e-12 for t in times) and len(times) >= 4
        x0 = mirror.state("robot1").pose.position.copy()
        mirror.set_mode("robot1", Mode.WALK)
        mirror.send_twist("robot1", Twist(0.5, 0.0, 0.0))
        assert mirror.state("robot1").mode is not Mode.WALK  # not yet: the world has not seen it
        t = 0.0
        for k in range(1, 51):  # one second in steps of 20 ms
            world.apply(mirror.take_commands())
            t_end = round(0.02 * k, 9)
            mirror.feed(world.frames([*mirror.requested(t_end), t_end]), {})
            mirror.advance(t_end)
            t = t_end
            if k == 1:
                assert mirror.state("robot1").mode is Mode.WALK
            if k < 50:
                mirror.send_twist("robot1", Twist(0.5, 0.0, 0.0))
        st = mirror.state("robot1")
        assert st.stamp == pytest.approx(t) and mirror.world.time == pytest.approx(world.backend.world.time)
        assert np.allclose(st.pose.position, world.backend.state("robot1").pose.position)
        assert np.allclose(mirror.world.data.qpos, world.backend.world.data.qpos)
        assert st.pose.position[0] - x0[0] > 0.1  # it walked forward
        assert len(imu) >= 190 and imu[-1].stamp == pytest.approx(1.0)  # 200 Hz, measured in the mirror
    finally:
        world.backend.close()
        mirror.close()
