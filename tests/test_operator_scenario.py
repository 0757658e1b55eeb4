"""A simulated robot's mission commanded over the operator link (paper Sec. III-A).

The whole single-robot stack (SimBackend, mapper, planner, controller, exploration) in a drift built
from boxes, with an OperatorNode on the same executor: the operator's go (with a time limit and a
turn) comes over TCP, the robot explores, telemetry streams back, the operator lowers the limit while
in contact and the robot enters MOVEBASE at that tick.
"""

from __future__ import annotations

import pytest

mujoco = pytest.importorskip("mujoco")
mjcf = pytest.importorskip("dm_control.mjcf")

from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.exploration import mission as mi  # noqa: E402
from minequad.exploration.state_machine import State  # noqa: E402
from minequad.operator import LinkGate, OperatorClient, OperatorConfig, OperatorNode  # noqa: E402
from minequad.robot.arena import ARENA_XML, Arena  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runconfig import RunConfig  # noqa: E402
from minequad.stack.robot import needed_streams  # noqa: E402

TOKEN = "scenario-token-0123456789"


def drift() -> Arena:
    """A straight 20 m drift, 4.4 m wide, closed behind the start."""
    root = mjcf.from_path(str(ARENA_XML))
    root.model = "drift"
    wb = root.worldbody
    wb.add("geom", name="ground", type="plane", size=[40, 40, 0.1], dclass="terrain")
    for name, pos, size in (
        ("left", (8.0, 2.2, 1.5), (11.0, 0.2, 1.6)),
        ("right", (8.0, -2.2, 1.5), (11.0, 0.2, 1.6)),
        ("back", (-3.2, 0.0, 1.5), (0.2, 2.4, 1.6)),
    ):
        wb.add("geom", name=name, type="box", size=list(size), pos=list(pos), dclass="terrain")
    wb.add("geom", name="roof", type="box", size=[11.0, 2.4, 0.1], pos=[8.0, 0, 3.1], dclass="terrain")
    return Arena(name="drift", mjcf_root=root, start_xy_yaw=(0.0, 0.0, 0.0))


def call(ex, op: OperatorNode, fut, t_end: float) -> dict:
    """Run the simulation until the queued request has been applied (by ``t_end`` at most)."""
    assert op.wait(10.0), "the request never reached the robot"
    while not fut.done():
        assert ex.backend.clock.now() < t_end, "not applied in time"
        mi.run(ex, 0.1)
    rep = fut.result(5.0)
    assert rep["ok"], rep
    return rep["result"]


def test_operator_sends_the_robot_out_and_calls_it_back_over_tcp():
    world = World(drift(), [RobotSpec("robot1", "kinematic", seed=2)])
    cfg = RunConfig.model_validate({"mission": {"go_at_s": 1e9}})  # no scripted go: the operator's, over TCP
    be = SimBackend(world, SimBackendConfig(seed=5).only(needed_streams(cfg, radio=True)))
    ex = mi.assemble(be, 300.0, [], cfg)
    m = ex.robot
    gate = LinkGate.from_backend(be, "robot1", "basestation")  # commands flow only over the radio
    op = OperatorNode(
        "robot1", m.sm, m.bus, OperatorConfig(token=TOKEN), backend=be, gate=gate, exploration=m.exploration
    )
    m.executor.add(op)
    try:
        mi.run(ex, 1.0)  # standing up in the staging area; the radio's first sample at 1 s
        assert m.sm.state is State.START and gate.connected  # (before it, the link would admit nothing)
        with OperatorClient(op.endpoint, TOKEN, timeout_s=10.0) as c:
            res = call(ex, op, c.submit("go", time_limit_s=60, turns=["L"]), 3.0)
            assert res["state"] == "EXPLORE" and m.sm.time_limit == 60 and m.sm.turns == ["L"]
            t_go = m.sm.started
            assert t_go == pytest.approx(res["t"]) and 1.0 <= t_go < 1.2
            assert list(m.exploration.explorer.queue) == ["L"]  # the turn reached the exploration queue
            assert c.subscribe(2.0) == 2.0
            mi.run(ex, 5.0)
            c.ping()  # answered after every telemetry frame already sent
            tel = c.poll_telemetry()
            assert len(tel) >= 8  # 2 Hz over 5 s of simulated time
            last = tel[-1]
            assert last["state"] == "EXPLORE" and last["mode"] == "walk" and not last["fallen"]
            assert last["turns_left"] == ["L"] and last["time_limit_s"] == 60
            assert last["link"]["connected"] and last["link"]["rssi_dbm"] > -90
            assert last["pose"]["position"][0] > 1.0  # the mapper's pose: walked down the drift
            assert last["elapsed_s"] == pytest.approx(last["t"] - t_go, abs=1e-3)
            # In contact, the operator shortens the limit below the elapsed time: MOVEBASE at that tick.
            t_now = m.backend.clock.now()
            res = call(ex, op, c.submit("set_time_limit", time_limit_s=3.0), t_now + 1.0)
            assert res["state"] == "MOVEBASE" and m.sm.state is State.MOVEBASE
            back = m.sm.log[-1]
            assert back.target is State.MOVEBASE and "time limit 3 s" in back.reason
            assert back.stamp == pytest.approx(res["t"])
            mi.run(ex, 1.0)
            c.ping()
            tel = c.poll_telemetry()
            assert tel and tel[-1]["state"] == "MOVEBASE" and tel[-1]["mode"] == "walk"
            # ESTOP sits the robot down at the very tick that applies it.
            res = call(ex, op, c.submit("estop"), m.backend.clock.now() + 1.0)
            assert res["state"] == "ESTOP" and res["telemetry"]["mode"] == "estop"
    finally:
        op.close()
        be.close()
