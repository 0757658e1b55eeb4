"""Messages, config loading and the node executor."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest

from minequad.backend import Backend, Capabilities
from minequad.clock import SimClock
from minequad.config import BaseConfig, load_config, parse_floats, save_config
from minequad.errors import UserError
from minequad.messages import BeamGeometry, LidarScan, Mode, Pose, RobotState, Twist
from minequad.runtime import Bus, Executor, Node


def test_pose_matrix_and_yaw():
    p = Pose.from_xy_yaw(1.0, 2.0, 0.5)
    m = p.matrix()
    assert np.allclose(m[:3, 3], [1.0, 2.0, 0.0])
    assert np.isclose(p.yaw, 0.5)
    assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3))


def test_pose_matrix_round_trip():
    m = Pose.from_xy_yaw(1.0, -2.0, 2.5, z=0.3).matrix()
    assert np.allclose(Pose.from_matrix(m).matrix(), m)


def test_pose_rejects_bad_quaternion():
    with pytest.raises(ValueError, match="unit length"):
        Pose(np.zeros(3), np.array([2.0, 0, 0, 0]))


def test_lidar_scan_shape_checks_name_the_field():
    r = np.ones((4, 8), np.float32)
    ok = dict(stamp=0.0, frame="os1", ranges=r, intensity=r, column_stamps=np.zeros(8),
              elevations=np.linspace(0.2, -0.2, 4), azimuths=np.linspace(0, 6, 8))
    scan = LidarScan(**ok)
    assert scan.points().shape == (32, 3)
    # every point is 1 m from the sensor
    assert np.allclose(np.linalg.norm(scan.points(), axis=1), 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="LidarScan.column_stamps"):
        LidarScan(**{**ok, "column_stamps": np.zeros(7)})


def test_twist_refuses_nan():
    with pytest.raises(ValueError, match="Twist.vx"):
        Twist(vx=float("nan"))


class _Planner(BaseConfig):
    cell_m: float = 0.1
    headings: int = 32


class _Cfg(BaseConfig):
    name: str = "robot1"
    planner: _Planner = _Planner()


def test_config_defaults_file_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: r2\nplanner:\n  headings: 16\n")
    cfg = load_config(_Cfg, f, ["planner.cell_m=0.2"])
    assert (cfg.name, cfg.planner.headings, cfg.planner.cell_m) == ("r2", 16, 0.2)
    out = save_config(cfg, tmp_path / "run")
    assert load_config(_Cfg, out) == cfg


def test_config_error_names_file_line_and_field(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: r2\nplanner:\n  headings: lots\n")
    with pytest.raises(UserError, match=r"c.yaml:3: planner.headings"):
        load_config(_Cfg, f)
    f.write_text("name: r2\nplaner: {}\n")
    with pytest.raises(UserError, match=r"c.yaml:2: planer"):
        load_config(_Cfg, f)
    f.write_text("name: [unclosed\n")
    with pytest.raises(UserError, match=r"c.yaml:\d+: invalid YAML"):
        load_config(_Cfg, f)
    f.write_bytes(b"name: r2\nplanner: {}\n# caf\xe9\n")  # Latin-1, not UTF-8
    with pytest.raises(UserError, match=r"c.yaml:3: not UTF-8 text \(byte 0xe9\)"):
        load_config(_Cfg, f)
    f.write_bytes(b"\xef\xbb\xbfname: r3\n")  # what some editors write first
    assert load_config(_Cfg, f).name == "r3"


class _FakeBackend(Backend):
    """Minimal backend for exercising the executor: records advance() calls."""

    def __init__(self):
        self.clock = SimClock()
        self.advanced: list[float] = []

    def robots(self):
        return ["r1"]

    def subscribe(self, robot, stream, callback):
        pass

    def send_twist(self, robot, twist):
        pass

    def set_mode(self, robot, mode):
        pass

    def state(self, robot):
        return RobotState(self.clock.now(), Pose(np.zeros(3)), Mode.SIT, False)

    def capabilities(self, robot):
        return Capabilities(True, "", frozenset())

    def extrinsics(self, robot):
        return {}

    def beam_geometry(self, robot):
        return BeamGeometry(np.zeros(1), np.zeros(1))

    def initial_pose(self, robot):
        return None

    def advance(self, t):
        assert t >= self.clock.now(), "time must never run backwards"
        self.clock.sleep_until(t)
        self.advanced.append(t)


class _Counter(Node):
    def __init__(self, name, rate, log):
        self.name, self.rate_hz, self.log = name, rate, log

    def tick(self, now):
        self.log.append((round(now, 6), self.name))


def test_executor_runs_each_node_at_its_rate_deterministically():
    runs = []
    for _ in range(2):
        be = _FakeBackend()
        ex = Executor(be)
        log: list = []
        ex.add(_Counter("fast", 10.0, log))
        ex.add(_Counter("slow", 2.0, log))
        ex.run_until(1.0)
        runs.append(log)
        assert be.clock.now() == 1.0
    assert runs[0] == runs[1]
    assert sum(1 for _, n in runs[0] if n == "fast") == 10
    assert sum(1 for _, n in runs[0] if n == "slow") == 2
    assert [t for t, _ in runs[0]] == sorted(t for t, _ in runs[0])


def test_executor_rejects_zero_rate():
    ex = Executor(_FakeBackend())
    with pytest.raises(ValueError, match="rate_hz"):
        ex.add(_Counter("bad", 0.0, []))


def test_bus_delivers_in_subscription_order():
    bus, got = Bus(), []
    bus.subscribe("t", lambda m: got.append(("a", m)))
    bus.subscribe("t", lambda m: got.append(("b", m)))
    bus.publish("t", 1)
    bus.publish("other", 2)
    assert got == [("a", 1), ("b", 1)]


def test_topics_are_namespaced_and_the_bus_checks_their_types():
    from minequad import topics
    from minequad.planning.node import PlannerStatus

    assert topics.MAP_POSE.of("robot2") == "robot2/map/pose"
    assert len({t.name for t in topics.TOPICS.values()}) == len(topics.TOPICS)
    assert topics.PLANNER_STATUS.message_type is PlannerStatus  # a subsystem's type, resolved lazily
    bus, got = Bus(), []
    bus.subscribe(topics.MAP_POSE.of("robot1"), got.append)
    pose = Pose.from_xy_yaw(1.0, 2.0, 0.3)
    bus.publish(topics.MAP_POSE.of("robot1"), pose)
    with pytest.raises(TypeError, match="robot1/map/pose: expected Pose, got bytes"):
        bus.publish(topics.MAP_POSE.of("robot1"), b"not a pose")
    bus.publish("robot1/undeclared", b"anything")
    assert got == [pose]


def test_config_error_from_set_is_not_blamed_on_the_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: r2\n")
    with pytest.raises(UserError, match=r"^--set 'planner.headings=lots': planner.headings"):
        load_config(_Cfg, f, ["planner.headings=lots"])


def test_parse_floats_for_cli_vectors():
    assert parse_floats("0.5, 0,-1", 3, "--twist") == (0.5, 0.0, -1.0)
    for bad in ("1,2", "1,x,2", "1,nan,2", "1,2,3,4"):
        want = r"^--twist '.*': expected 3 comma-separated numbers \(vx,vy,wz\)$"
        with pytest.raises(UserError, match=want):
            parse_floats(bad, 3, "--twist", "vx,vy,wz")


def test_config_models_forbid_unknown_keys():
    with pytest.raises(pydantic.ValidationError):
        _Cfg.model_validate({"nmae": "x"})


def test_config_layers_go_into_their_sections_and_errors_name_the_layer(tmp_path):
    import pydantic

    from minequad.config import BaseConfig, load_layers

    class Inner(BaseConfig):
        a: int = 1
        b: int = pydantic.Field(2, ge=0)

    class Tree(BaseConfig):
        inner: Inner = Inner()
        c: str = "x"

    section = tmp_path / "inner.yaml"
    section.write_text("a: 5\n")
    tree = tmp_path / "tree.yaml"
    tree.write_text("inner:\n  b: 7\nc: y\n")
    cfg = load_layers(Tree, [(section, ("inner",)), (tree, ())], ["inner.a=9"])
    assert (cfg.inner.a, cfg.inner.b, cfg.c) == (9, 7, "y")  # later layers win, key by key
    assert load_layers(Tree, [(section, ("inner",)), (tree, ())]).inner.a == 5
    section.write_text("a: 5\nb: -1\n")
    with pytest.raises(UserError, match=rf"{section}:2: b: Input should be greater than or equal to 0"):
        load_layers(Tree, [(section, ("inner",)), (tree, ())])
    with pytest.raises(UserError, match=r"--set 'inner.b=-3': inner.b: Input should be greater"):
        load_layers(Tree, [(tree, ())], ["inner.b=-3"])
