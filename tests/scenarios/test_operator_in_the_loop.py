"""Scenario: the operator in the loop of a simulated robot's mission (paper Sec. III-A).

The whole single-robot stack (SimBackend, mapper, planner, controller, exploration) in a drift built
from boxes, with an OperatorNode on the same executor, every command over TCP and through the radio's
gate: go with a turn, telemetry, STOP and resume, ESTOP (down within 0.5 s, deaf to twists until
cleared), return to base by command, and a time limit lowered in contact that sends the robot home.
Outcomes are read from the simulator's ground truth, never from what the stack says of itself.
"""

from __future__ import annotations

import pytest

mujoco = pytest.importorskip("mujoco")

from arenas import drift  # noqa: E402
from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.exploration import mission as mi  # noqa: E402
from minequad.exploration.state_machine import State  # noqa: E402
from minequad.messages import Mode, Twist  # noqa: E402
from minequad.operator import LinkGate, OperatorClient, OperatorConfig, OperatorNode  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runconfig import RunConfig  # noqa: E402
from minequad.stack.robot import needed_streams  # noqa: E402

pytestmark = pytest.mark.scenario

TOKEN = "scenario-token-0123456789"


def call(ex, op: OperatorNode, fut, t_end: float) -> dict:
    """Run the simulation until the queued request has been applied (by ``t_end`` at most)."""
    assert op.wait(10.0), "the request never reached the robot"
    while not fut.done():
        assert ex.backend.clock.now() < t_end, "not applied in time"
        mi.run(ex, 0.1)
    rep = fut.result(5.0)
    assert rep["ok"], rep
    return rep["result"]


def mission(cfg: RunConfig | None = None):
    """The robot in the drift with its stack and an operator link gated by the radio; no scripted go."""
    world = World(drift(), [RobotSpec("robot1", "kinematic", seed=2)])
    cfg = cfg or RunConfig.model_validate({"mission": {"go_at_s": 1e9}})  # the operator's go, over TCP
    be = SimBackend(world, SimBackendConfig(seed=5).only(needed_streams(cfg, radio=True)))
    ex = mi.assemble(be, 300.0, [], cfg)
    m = ex.robot
    gate = LinkGate.from_backend(be, "robot1", "basestation")  # commands flow only over the radio
    op = OperatorNode(
        "robot1", m.sm, m.bus, OperatorConfig(token=TOKEN), backend=be, gate=gate, exploration=m.exploration
    )
    m.executor.add(op)
    return be, ex, m, op


def truth(be):
    """Ground truth: (x, trunk height, speed) of the robot."""
    st = be.state("robot1")
    p = st.pose.position
    return float(p[0]), float(p[2]), float(abs(st.twist.vx))


def test_stop_resume_estop_and_return_to_base_by_command():
    be, ex, m, op = mission()
    try:
        mi.run(ex, 1.0)
        with OperatorClient(op.endpoint, TOKEN, timeout_s=10.0) as c:
            call(ex, op, c.submit("go", time_limit_s=240, turns=["L"]), 3.0)
            mi.run(ex, 6.0)
            x_out, h_stand, v = truth(be)
            assert x_out > 1.5 and v > 0.2 and h_stand > 0.4  # out and walking
            # STOP: it halts where it is and stays
            res = call(ex, op, c.submit("stop"), be.clock.now() + 1.0)
            assert res["state"] == "STOP"
            mi.run(ex, 1.5)
            x_stop, _, v = truth(be)
            assert v < 0.05
            mi.run(ex, 2.0)
            assert abs(truth(be)[0] - x_stop) < 0.05
            # resume: exploring again, further down the drift
            assert call(ex, op, c.submit("resume"), be.clock.now() + 1.0)["state"] == "EXPLORE"
            mi.run(ex, 4.0)
            x_resumed = truth(be)[0]
            assert x_resumed > x_stop + 0.5
            # ESTOP: down within 0.5 s of the tick that applied it, and deaf to twists until cleared
            res = call(ex, op, c.submit("estop"), be.clock.now() + 1.0)
            t_estop = res["t"]
            assert res["state"] == "ESTOP" and be.state("robot1").mode is Mode.ESTOP
            mi.run(ex, t_estop + 0.5 - be.clock.now())
            _, h, _ = truth(be)
            assert h < 0.25, f"trunk at {h:.2f} m 0.5 s after ESTOP"
            x_down = truth(be)[0]
            for _ in range(10):
                be.send_twist("robot1", Twist(0.8, 0.0, 0.0))
                mi.run(ex, 0.1)
            assert abs(truth(be)[0] - x_down) < 0.05 and truth(be)[1] < 0.25
            assert call(ex, op, c.submit("resume"), be.clock.now() + 1.0)["state"] == "EXPLORE"
            mi.run(ex, 4.0)
            x_cleared, h, _ = truth(be)
            assert h > 0.4 and x_cleared > x_down + 0.3  # stood up and walks on
            # return to base by command: it turns round and walks home
            res = call(ex, op, c.submit("return_to_base"), be.clock.now() + 1.0)
            assert res["state"] == "MOVEBASE" and "operator return to base" in m.sm.log[-1].reason
            mi.run(ex, 12.0)  # turning round in the drift takes a few seconds
            assert truth(be)[0] < x_cleared - 2.5
            assert not be.state("robot1").fallen
    finally:
        op.close()
        be.close()


def test_operator_sends_the_robot_out_and_calls_it_back_over_tcp():
    be, ex, m, op = mission()
    try:
        mi.run(ex, 1.0)  # standing up in the staging area; the radio's first sample at 1 s
        assert m.sm.state is State.START and op.gate.connected  # (before it, the link would admit nothing)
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
