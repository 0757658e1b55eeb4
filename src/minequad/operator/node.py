"""OperatorNode: the robot's operator link as a runtime Node (paper Sec. II-B, III-A).

The TCP server thread only queues requests; :meth:`OperatorNode.tick` applies them to the
StateMachine at node time and replies, then pushes telemetry to subscribed clients. In simulation that
is simulated time, so a run with an operator in it stays deterministic; on the robot the same node
runs on the wall clock (:meth:`OperatorNode.wait` wakes the loop when a command arrives).

Launch-manager commands (``subsystems``, ``subsystem_start|stop|restart``) do not touch the mission:
they run on a worker thread as soon as they arrive, since stopping a process may take its stop
timeout, and the robot's tick must not wait for it.

With a :class:`LinkGate` (the simulator's radio, peer ``basestation``) commands and telemetry flow only
while the link is up: a command whose tick finds the link down is lost, as it would be over the air.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from minequad import topics
from minequad.messages import LinkQuality, Pose
from minequad.operator import protocol as pr
from minequad.operator.config import OperatorConfig
from minequad.operator.server import LinkServer, Request
from minequad.runtime import Bus, Node

log = logging.getLogger(__name__)


class LinkGate:
    """Whether the radio link to ``peer`` is up, from ``LinkQuality`` messages (down until one says up)."""

    def __init__(self, peer: str = "basestation", connected: bool = False) -> None:
        self.peer = peer
        self.connected = connected
        self.last: LinkQuality | None = None

    def on_link(self, msg: LinkQuality) -> None:
        if msg.peer == self.peer:
            self.connected, self.last = bool(msg.connected), msg

    @classmethod
    def from_backend(cls, backend: Any, robot: str, peer: str = "basestation") -> LinkGate:
        """Gate on a backend's ``link`` stream (SimBackend: include "link" in its streams)."""
        gate = cls(peer)
        backend.subscribe(robot, "link", gate.on_link)
        return gate


REFUSED = {
    "go": "go is accepted only in START",
    "stop": "already stopped",
    "estop": "already in ESTOP",
    "resume": "resume is accepted only in STOP or ESTOP",
    "set_turns": "the turn specification can be set only in START",
    "return_to_base": "return to base is accepted only in EXPLORE",
    "set_time_limit": "the time limit can be changed only in START or while in contact",
}


class OperatorNode(Node):
    """Serves the operator link of ``robot``.

    - ``state_machine``: the robot's :class:`~minequad.exploration.state_machine.StateMachine` (None:
      mission commands are refused, e.g. on a launch-manager-only endpoint);
    - ``bus``: for ``{robot}/map/pose`` (telemetry pose); applied commands are published on
      ``{robot}/operator/command``;
    - ``backend``: mode and fall flag in telemetry (``backend.state(robot)``);
    - ``launch``: a :class:`~minequad.launch.manager.LaunchManager` for the subsystem commands;
    - ``gate``: a :class:`LinkGate`;
    - ``exploration``: the robot's ExplorationNode, for the state label and the turns left in
      telemetry (it loads the state machine's turn specification at go).
    """

    name = "operator"
    streams = ("link",)  # with a LinkGate on the backend's radio
    start_offset_s = 0.14

    def __init__(
        self,
        robot: str,
        state_machine: Any = None,
        bus: Bus | None = None,
        config: OperatorConfig | None = None,
        *,
        backend: Any = None,
        launch: Any = None,
        gate: LinkGate | None = None,
        exploration: Any = None,
    ) -> None:
        self.cfg = cfg = config or OperatorConfig()
        self.rate_hz = cfg.rate_hz
        self.robot, self.sm, self.bus, self.backend = robot, state_machine, bus, backend
        self.launch, self.gate, self.exploration = launch, gate, exploration
        self.pose: Pose | None = None
        self.pose_at: float | None = None
        self.now: float | None = None
        self.seq = 0
        self.counters = {"applied": 0, "refused": 0, "dropped_no_link": 0, "link_restarts": 0}
        self._pending: queue.SimpleQueue[Request] = queue.SimpleQueue()
        self._arrived = threading.Event()
        self._workers = ThreadPoolExecutor(max_workers=2, thread_name_prefix=f"operator-launch-{robot}")
        if bus is not None:
            bus.subscribe(topics.MAP_POSE.of(robot), self._on_pose)
        token = pr.load_token(cfg.token, cfg.token_file)
        host = cfg.bind.rpartition(":")[0].strip("[]")
        if token is None and host not in ("127.0.0.1", "localhost", "::1"):
            from minequad.errors import UserError

            raise UserError(
                f"operator: bind {cfg.bind}: serving beyond loopback needs a token "
                "(token_file; `minequad operator token --out FILE` makes one)"
            )
        self._token = token
        try:
            self.server = LinkServer(cfg, robot, token, self._dispatch, self._link_up)
        except (ValueError, OSError) as e:
            from minequad.errors import UserError

            raise UserError(
                f"operator: bind {cfg.bind}: cannot listen: {getattr(e, 'strerror', None) or e}"
            ) from None
        self._closed = False

    def _link_up(self) -> bool:
        return self.gate is None or self.gate.connected

    @property
    def endpoint(self) -> str:
        """host:port the link listens on (the ephemeral port once bound)."""
        return self.server.endpoint

    def _on_pose(self, pose: Pose) -> None:
        self.pose, self.pose_at = pose, self.now

    # ------------------------------------------------------------------ from the server thread
    def _dispatch(self, req: Request) -> None:
        if req.cmd in pr.LAUNCH_COMMANDS:
            if self.launch is None:
                self.server.send_reply(
                    req, error=pr.ProtocolError("unavailable", "no launch manager on this endpoint", "cmd")
                )
            elif self.gate is not None and not self.gate.connected:
                self.counters["dropped_no_link"] += 1
            else:
                self._workers.submit(self._launch_command, req)
            return
        self._pending.put(req)
        self._arrived.set()

    def wait(self, timeout: float) -> bool:
        """Block until a request is queued or ``timeout`` passes (wall-clock loops tick on arrival)."""
        got = self._arrived.wait(timeout)
        self._arrived.clear()
        return got

    def serve(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Tick on this thread until ``stop``, at the node's rate and at once when a command arrives: a
        link with no executor of its own (the launch manager's)."""
        while not stop.is_set():
            self.wait(1.0 / self.rate_hz)
            self.tick(clock())

    # ------------------------------------------------------------------ the node
    def tick(self, now: float) -> None:
        self.now = now
        if not self.server.alive and not self._closed:
            self._restart_server()
        link_up = self.gate is None or self.gate.connected
        while True:
            try:
                req = self._pending.get_nowait()
            except queue.Empty:
                break
            if not link_up:
                self.counters["dropped_no_link"] += 1
                continue
            self._apply(req, now)
        if self.sm is not None:
            self.sm.tick(now)  # a lowered limit takes effect now, not at the exploration node's next sweep
        if link_up:
            self.seq += 1
            self.server.push_telemetry(self.telemetry(now), now, self.seq, 0.5 / self.rate_hz)

    def _restart_server(self) -> None:
        """Watchdog: the serving thread died (its port is closed); serve the same port again, so that
        STOP and ESTOP stay possible. Requests queued from the dead server's clients get no reply."""
        old = self.server
        old.close()
        cfg = self.cfg.model_copy(update={"bind": old.endpoint})  # the port it had, ephemeral or not
        try:
            self.server = LinkServer(cfg, self.robot, self._token, self._dispatch, self._link_up)
        except OSError as e:
            log.error("operator: cannot serve %s again (%s); trying at the next tick", cfg.bind, e)
            self.server = old
            return
        self.counters["link_restarts"] += 1
        log.error("operator: link server restarted on %s after: %s", self.server.endpoint, old.failure)

    def no_mission_reason(self) -> str:
        """Why mission commands are refused on an endpoint without a state machine."""
        return "no state machine on this endpoint (a launch-manager link)"

    def _apply(self, req: Request, now: float) -> None:
        sm = self.sm
        if req.cmd == "status":  # a snapshot at this tick (a launch-manager link: its subsystems)
            self.server.send_reply(req, self.telemetry(now))
            return
        if sm is None:
            err = pr.ProtocolError("unavailable", self.no_mission_reason(), "cmd")
            self.server.send_reply(req, error=err)
            return
        cmd, a = req.cmd, req.args
        before = sm.state
        if cmd == "go":
            ok = sm.state.value == "START"
            if ok:  # limit and turns are set only when the go itself is accepted
                if a["time_limit_s"] is not None:
                    sm.set_time_limit(now, a["time_limit_s"])
                if a["turns"] is not None:
                    self._set_turns(a["turns"])
                ok = sm.go(now)
        elif cmd == "stop":
            ok = sm.stop(now)
        elif cmd == "estop":
            ok = sm.estop(now)
        elif cmd == "resume":
            ok = sm.resume(now)
        elif cmd == "set_time_limit":
            ok = sm.set_time_limit(now, a["time_limit_s"], in_contact=True)  # it reached us: in contact
        elif cmd == "set_turns":
            ok = self._set_turns(a["turns"])
        elif cmd == "return_to_base":
            ok = sm.return_to_base(now, "operator return to base")
        else:  # check_envelope admits nothing else here
            raise AssertionError(cmd)
        if ok:
            sm.tick(now)
            if self.backend is not None and sm.state is not before:
                # The mode follows at once (ESTOP sits the robot down at this tick, not at the
                # exploration node's next sweep, which then finds the mode already set).
                from minequad.exploration.node import MODES

                self.backend.set_mode(self.robot, MODES[sm.state])
            self.counters["applied"] += 1
            if self.bus is not None:
                self.bus.publish(topics.OPERATOR_COMMAND.of(self.robot), {"t": now, "cmd": cmd, "args": a})
            log.info(
                "%s t=%.2f operator %s %s: %s -> %s",
                self.robot,
                now,
                cmd,
                a or "",
                before.value,
                sm.state.value,
            )
            self.server.send_reply(
                req, {"applied": True, "state": sm.state.value, "t": now, "telemetry": self.telemetry(now)}
            )
        else:
            self.counters["refused"] += 1
            self.server.send_reply(
                req,
                error=pr.ProtocolError(
                    "refused", f"{cmd} refused: {REFUSED[cmd]} (state {sm.state.value})", "cmd"
                ),
            )

    def _set_turns(self, turns: list[str]) -> bool:
        return self.sm.set_turns(turns)  # the exploration node loads sm.turns at go

    def _launch_command(self, req: Request) -> None:
        lm, cmd, name = self.launch, req.cmd, req.args.get("name")
        try:
            if cmd == "subsystems":
                self.server.send_reply(req, {"subsystems": lm.status()})
                return
            if name not in lm.names():
                raise pr.ProtocolError(
                    "unknown_subsystem",
                    f"unknown subsystem {name!r} (known: {', '.join(lm.names()) or 'none'})",
                    "args.name",
                )
            action = {"subsystem_start": lm.start, "subsystem_stop": lm.stop, "subsystem_restart": lm.restart}
            action[cmd](name)
            self.server.send_reply(req, {"subsystem": lm.status(name)})
        except pr.ProtocolError as e:
            self.server.send_reply(req, error=e)
        except Exception as e:  # a failing start (bad argv, cwd) is the operator's to see, not a crash
            log.exception("operator: %s %s failed", cmd, name)
            self.server.send_reply(req, error=pr.ProtocolError("failed", f"{cmd} {name}: {e}"))

    # ------------------------------------------------------------------ telemetry
    def telemetry(self, now: float) -> dict:
        out: dict[str, Any] = {"robot": self.robot, "t": round(now, 3)}
        sm = self.sm
        if sm is not None:
            last = sm.log[-1]
            turns = list(sm.turns)
            ex = getattr(self.exploration, "explorer", None)
            if ex is not None and sm.started is not None:
                turns = list(ex.queue)
            out.update(
                state=sm.state.value,
                label=getattr(self.exploration, "state_label", sm.state.value),
                elapsed_s=round(sm.elapsed(now), 3),
                time_limit_s=sm.time_limit,
                remaining_s=None if sm.started is None else round(sm.time_limit - sm.elapsed(now), 3),
                turns_left=turns,
                last_transition=last.as_dict(),
            )
        if self.pose is not None:
            p = self.pose
            out["pose"] = {
                "position": [round(float(v), 3) for v in p.position],
                "yaw": round(float(p.yaw), 4),
                "age_s": None if self.pose_at is None else round(now - self.pose_at, 3),
            }
        if self.backend is not None:
            st = self.backend.state(self.robot)
            out.update(mode=st.mode.value, fallen=bool(st.fallen))
            if st.battery_v is not None:
                out["battery_v"] = round(float(st.battery_v), 2)
        if self.gate is not None and self.gate.last is not None:
            q = self.gate.last
            out["link"] = {
                "connected": q.connected,
                "rssi_dbm": round(float(q.rssi_dbm), 1),
                "bandwidth_bps": float(q.bandwidth_bps),
            }
        if self.launch is not None:
            out["subsystems"] = {s["name"]: s["state"] for s in self.launch.status()}
        return out

    def close(self) -> None:
        self._closed = True
        self.server.close()
        self._workers.shutdown(wait=True, cancel_futures=True)
