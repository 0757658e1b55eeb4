"""The operator link over real loopback TCP against a real StateMachine (paper Sec. II-B, III-A).

The tests drive the node's tick themselves, at chosen node times: a request is sent, the test waits
until the server thread has queued it (``node.wait``), ticks the node, and only then gets the reply,
so every command is applied at a known node time.
"""

from __future__ import annotations

import itertools
import json
import socket
import time

import pytest

from minequad import topics
from minequad.errors import UserError
from minequad.exploration.state_machine import State, StateMachine
from minequad.messages import LinkQuality, Pose
from minequad.operator import (
    LinkError,
    LinkGate,
    OperatorClient,
    OperatorConfig,
    OperatorError,
    OperatorNode,
)
from minequad.operator import protocol as pr
from minequad.runtime import Bus

TOKEN = "0123456789abcdef0123456789abcdef"


@pytest.fixture
def link():
    made = []

    def make(sm=None, token=TOKEN, **kw):
        sm = sm if sm is not None else StateMachine(300.0)
        node = OperatorNode("robot1", sm, kw.pop("bus", None), OperatorConfig(token=token), **kw)
        made.append(node)
        return node, sm

    yield make
    for n in made:
        n.close()


def call(node: OperatorNode, client: OperatorClient, t: float, cmd: str, **args) -> dict:
    """Send, wait until queued, tick at node time ``t``, return the reply frame."""
    fut = client.submit(cmd, **args)
    assert node.wait(5.0), f"{cmd} never reached the node"
    assert not fut.done()  # nothing is applied (or answered) before the tick
    node.tick(t)
    return fut.result(5.0)


def until(pred, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "condition not met in time"
        time.sleep(0.005)


def ok(rep: dict) -> dict:
    assert rep["ok"], rep
    return rep["result"]


def err(rep: dict) -> dict:
    assert not rep["ok"], rep
    return rep["error"]


def test_every_command_is_applied_to_the_state_machine_at_node_time(link):
    node, sm = link()
    with OperatorClient(node.endpoint, TOKEN) as c:
        assert c.robot == "robot1" and c.auth == pr.AUTH_HMAC
        st = ok(call(node, c, 0.5, "status"))
        assert st["state"] == "START" and st["time_limit_s"] == 300.0 and st["t"] == 0.5
        assert ok(call(node, c, 0.6, "set_time_limit", time_limit_s=120))["state"] == "START"
        assert sm.time_limit == 120.0
        ok(call(node, c, 0.7, "set_turns", turns=["left", "R", "l"]))
        assert sm.turns == ["L", "R", "L"]
        res = ok(call(node, c, 1.0, "go"))
        assert res["state"] == "EXPLORE" and res["t"] == 1.0 and sm.started == 1.0
        e = err(call(node, c, 1.1, "go"))
        assert e["code"] == "refused" and "START" in e["message"] and "EXPLORE" in e["message"]
        assert err(call(node, c, 1.2, "set_turns", turns=["R"]))["code"] == "refused"
        assert ok(call(node, c, 2.0, "stop"))["state"] == "STOP"
        assert err(call(node, c, 2.1, "stop"))["code"] == "refused"
        assert ok(call(node, c, 3.0, "resume"))["state"] == "EXPLORE"
        assert ok(call(node, c, 4.0, "estop"))["state"] == "ESTOP"
        assert ok(call(node, c, 5.0, "resume"))["state"] == "EXPLORE"
        assert err(call(node, c, 5.5, "resume"))["code"] == "refused"
        # Lowering the limit below the elapsed time sends the robot home at this very tick.
        res = ok(call(node, c, 10.0, "set_time_limit", time_limit_s=5))
        assert res["state"] == "MOVEBASE" and sm.state is State.MOVEBASE
        assert err(call(node, c, 10.5, "return_to_base"))["code"] == "refused"
    reasons = [h["reason"] for h in sm.history()]
    assert "operator command" in reasons and "operator STOP" in reasons and "operator ESTOP" in reasons
    assert sm.history()[-1]["t"] == 10.0 and "time limit 5 s" in sm.history()[-1]["reason"]
    assert node.counters["applied"] == 8 and node.counters["refused"] == 5


def test_go_sets_limit_and_turns_and_return_to_base_recalls(link):
    bus = Bus()
    seen = []
    bus.subscribe(topics.OPERATOR_COMMAND.of("robot1"), seen.append)
    node, sm = link(bus=bus)
    with OperatorClient(node.endpoint, TOKEN) as c:
        res = ok(call(node, c, 2.0, "go", time_limit_s=45, turns=["R", "right"]))
        assert res["telemetry"]["time_limit_s"] == 45 and res["telemetry"]["turns_left"] == ["R", "R"]
        assert sm.state is State.EXPLORE and sm.time_limit == 45 and sm.turns == ["R", "R"]
        bus.publish(topics.MAP_POSE.of("robot1"), Pose.from_xy_yaw(3.0, -1.0, 0.5))
        tel = ok(call(node, c, 2.5, "status"))
        assert tel["pose"]["position"][:2] == [3.0, -1.0] and tel["pose"]["yaw"] == pytest.approx(0.5)
        assert tel["elapsed_s"] == 0.5 and tel["remaining_s"] == 44.5
        assert ok(call(node, c, 3.0, "return_to_base"))["state"] == "MOVEBASE"
        # A refused go changes nothing, not even the limit it carried.
        assert err(call(node, c, 3.1, "go", time_limit_s=999))["code"] == "refused"
        assert sm.time_limit == 45
    assert [s["cmd"] for s in seen] == ["go", "return_to_base"] and seen[0]["t"] == 2.0
    assert sm.log[-1].reason == "operator return to base"


def test_telemetry_is_pushed_at_the_subscribed_rate_in_node_time(link):
    node, sm = link()
    with OperatorClient(node.endpoint, TOKEN) as c, OperatorClient(node.endpoint, TOKEN) as c2:
        assert c.subscribe(10.0) == 10.0
        assert c2.subscribe(1000.0) == 20.0  # capped at telemetry_max_hz
        for k in range(1, 41):  # 2 s of node time at the node's 20 Hz
            node.tick(k / 20)
        c.ping(), c2.ping()  # replies come after every frame sent before them
        got, got2 = c.poll_telemetry(), c2.poll_telemetry()
        assert len(got) == 20 and len(got2) == 40
        assert [g["t"] for g in got[:3]] == [0.05, 0.15, 0.25]
        assert all(g["state"] == "START" and g["robot"] == "robot1" for g in got)
        assert c.subscribe(0) == 0.0
        node.tick(2.05)
        c.ping(), c2.ping()
        assert c.poll_telemetry() == [] and len(c2.poll_telemetry()) == 1
        node.tick(2.1)
        assert next(c2.telemetry(timeout=5.0))["t"] == 2.1


def raw(node: OperatorNode):
    s = socket.create_connection(tuple(node.server.address), timeout=5)
    f = s.makefile("rb")
    hello = json.loads(f.readline())
    return s, f, hello


def test_bad_frames_and_fields_get_clear_errors_and_the_server_keeps_serving(link):
    node, sm = link(token=None)  # loopback without a token
    s, f, hello = raw(node)
    assert hello["type"] == "hello" and hello["v"] == 1 and hello["auth"] == "none"

    def send(data: bytes) -> dict:
        s.sendall(data)
        return json.loads(f.readline())

    cases = [
        (b"not json\n", "bad_frame", None),
        (b"[1, 2]\n", "bad_frame", None),
        (b"\xff\xfe\n", "bad_frame", None),
        (b'{"id": 1, "cmd": "ping"}\n', "bad_version", "v"),
        (b'{"v": 2, "id": 1, "cmd": "ping"}\n', "bad_version", "v"),
        (b'{"v": 1, "cmd": "ping"}\n', "bad_request", "id"),
        (b'{"v": 1, "id": true, "cmd": "ping"}\n', "bad_request", "id"),
        (b'{"v": 1, "id": 2, "cmd": "fly"}\n', "unknown_command", "cmd"),
        (b'{"v": 1, "id": 3, "cmd": "go", "args": []}\n', "bad_request", "args"),
        (b'{"v": 1, "id": 4, "cmd": "go", "args": {"time_limit_s": -1}}\n', "bad_request",
         "args.time_limit_s"),
        (b'{"v": 1, "id": 5, "cmd": "set_time_limit", "args": {}}\n', "bad_request", "args.time_limit_s"),
        (b'{"v": 1, "id": 6, "cmd": "set_time_limit", "args": {"time_limit_s": "10"}}\n', "bad_request",
         "args.time_limit_s"),
        (b'{"v": 1, "id": 7, "cmd": "set_time_limit", "args": {"time_limit_s": NaN}}\n', "bad_frame", None),
        (b'{"v": 1, "id": 8, "cmd": "set_turns", "args": {"turns": ["L", "up"]}}\n', "bad_request",
         "args.turns.1"),
        (b'{"v": 1, "id": 9, "cmd": "set_turns", "args": {"turns": "LR"}}\n', "bad_request", "args.turns"),
        (b'{"v": 1, "id": 10, "cmd": "stop", "args": {"now": 1}}\n', "bad_request", "args.now"),
        (b'{"v": 1, "id": 11, "cmd": "ping", "extra": 1}\n', "bad_request", "extra"),
        (b'{"v": 1, "id": 12, "cmd": "subsystem_stop", "args": {"name": ""}}\n', "bad_request", "args.name"),
        (b"x" * 70_000 + b"\n", "frame_too_large", None),  # over max_frame_bytes in one line
    ]
    for data, code, field in cases:
        rep = send(data)
        assert rep["type"] == "reply" and not rep["ok"], (data[:60], rep)
        assert rep["error"]["code"] == code and rep["error"]["field"] == field, (data[:60], rep)
        if data.startswith(b'{"v": 1, "id": ') and field not in ("id", None):
            assert rep["id"] == json.loads(data.replace(b"NaN", b"0"))["id"]
    # An oversized frame arriving in pieces: one error, the rest of it is skipped, then it serves again.
    s.sendall(b"y" * 40_000)
    s.sendall(b"y" * 40_000)
    assert send(b"y" * 10 + b'\n{"v": 1, "id": "p", "cmd": "ping"}\n')["error"]["code"] == "frame_too_large"
    assert json.loads(f.readline())["id"] == "p"
    # Launch-manager commands with none attached: refused, named.
    e = send(b'{"v": 1, "id": 13, "cmd": "subsystems"}\n')["error"]
    assert e["code"] == "unavailable" and "launch manager" in e["message"]
    s.close()
    # The state machine is untouched and a fresh client is served.
    assert sm.state is State.START
    with OperatorClient(node.endpoint) as c:
        assert ok(call(node, c, 1.0, "go"))["state"] == "EXPLORE"
    assert node.server.counters["errors"] >= len(cases)


def sealed_raw(node: OperatorNode):
    s, f, hello = raw(node)
    nonce = pr.new_nonce()
    mac = pr.proof(TOKEN.encode(), "client", hello["challenge"], nonce)
    s.sendall(pr.encode({"v": 1, "id": "a", "cmd": "auth", "args": {"nonce": nonce, "mac": mac}}))
    rep = json.loads(f.readline())
    assert rep["ok"] and rep["result"]["mac"] == pr.proof(TOKEN.encode(), "server", hello["challenge"], nonce)
    return s, f, pr.Sealer(TOKEN.encode(), hello["challenge"], nonce, "client")


def test_authentication_is_required_and_frames_are_sealed(link):
    node, sm = link()
    with pytest.raises(LinkError, match="refused: wrong token"):
        OperatorClient(node.endpoint, "f" * 32)
    with pytest.raises(LinkError, match="requires a token"):
        OperatorClient(node.endpoint, None)
    # Before authenticating nothing but auth is served.
    s, f, hello = raw(node)
    assert hello["auth"] == pr.AUTH_HMAC
    s.sendall(pr.encode({"v": 1, "id": 1, "cmd": "go"}))
    assert json.loads(f.readline())["error"]["code"] == "unauthenticated"
    # Authenticate by hand, send one good sealed frame, then replay it: refused and closed.
    s.close()
    s, f, sealer = sealed_raw(node)
    frame = pr.encode(sealer.seal({"v": 1, "id": 2, "cmd": "ping"}))
    s.sendall(frame)
    assert json.loads(f.readline())["ok"]
    s.sendall(frame)  # replayed
    assert json.loads(f.readline())["error"]["code"] == "bad_mac"
    assert f.readline() == b""  # closed by the robot
    s.close()
    # Altering a sealed frame in flight (a status turned into a go) is caught the same way.
    s, f, sealer = sealed_raw(node)
    forged = sealer.seal({"v": 1, "id": 3, "cmd": "status"})
    forged["cmd"] = "go"
    s.sendall(pr.encode(forged))
    assert json.loads(f.readline())["error"]["code"] == "bad_mac"
    assert f.readline() == b""
    s.close()
    assert sm.state is State.START and node.server.counters["auth_failures"] >= 2
    with OperatorClient(node.endpoint, TOKEN) as c:
        assert ok(call(node, c, 1.0, "status"))["state"] == "START"


def test_serving_beyond_loopback_needs_a_token():
    with pytest.raises(UserError, match="needs a token"):
        OperatorNode("robot1", StateMachine(10.0), None, OperatorConfig(bind="0.0.0.0:0"))
    with pytest.raises(UserError, match="too short"):
        OperatorNode("robot1", StateMachine(10.0), None, OperatorConfig(token="short"))
    for bind in ("nohost", "127.0.0.1:99999", "256.1.1.1:7300"):
        with pytest.raises(UserError, match="cannot listen"):
            OperatorNode("robot1", StateMachine(10.0), None, OperatorConfig(bind=bind, token=TOKEN))


def test_the_link_gate_drops_commands_and_telemetry_while_the_radio_is_down(link):
    gate = LinkGate("basestation")
    node, sm = link(gate=gate, token=None)
    gate.on_link(LinkQuality(0.0, "basestation", True, -60.0, 5e6))
    with OperatorClient(node.endpoint) as c:
        c.subscribe(20.0)
        node.tick(0.05)
        assert c.next_telemetry(5.0)["link"]["connected"] is True
        # Queued while the link was up, ticked after it went down: lost.
        fut = c.submit("go")
        assert node.wait(5.0)
        gate.on_link(LinkQuality(1.0, "basestation", False, -110.0, 0.0))
        gate.on_link(LinkQuality(1.0, "robot2", True, -40.0, 5e6))  # another peer: not our link
        node.tick(1.1)
        assert node.counters["dropped_no_link"] == 1 and sm.state is State.START
        # Arriving while the link is down: never admitted, not even the link's own ping.
        ping, status = c.submit("ping"), c.submit("status")
        until(lambda: node.server.counters["dropped_no_link"] == 2)
        node.tick(1.2)
        node.tick(1.3)
        gate.on_link(LinkQuality(2.0, "basestation", True, -70.0, 2e6))
        assert ok(call(node, c, 2.5, "go"))["state"] == "EXPLORE" and sm.started == 2.5
        assert not ping.done() and not status.done() and not fut.done()
        c.ping()  # its reply follows the telemetry of the last tick
        tel = [t["t"] for t in c.poll_telemetry()]
        assert 1.1 not in tel and 1.2 not in tel and 1.3 not in tel and 2.5 in tel


def test_protocol_turns_and_token_helpers(tmp_path):
    assert pr.parse_turns(["l", "Left", "R", "right "]) == ["L", "L", "R", "R"]
    with pytest.raises(pr.ProtocolError) as e:
        pr.parse_turns(["L", 3])
    assert e.value.field == "args.turns.1"
    p = tmp_path / "tok"
    p.write_text(TOKEN + "\n")
    assert pr.load_token(token_file=p) == TOKEN.encode()
    with pytest.raises(UserError, match="cannot read"):
        pr.load_token(token_file=tmp_path / "missing")
    with pytest.raises(LinkError, match="cannot connect"):
        OperatorClient("127.0.0.1:1", timeout_s=1.0)
    with pytest.raises(LinkError, match="expected host:port"):
        OperatorClient("robot1", timeout_s=1.0)


def test_blocking_client_against_a_node_ticking_on_its_own_thread(link):
    """As on the robot: the node's loop wakes when a command arrives (``wait``) and ticks."""
    import threading

    node, sm = link()
    stop = threading.Event()
    ticks = itertools.count(1)
    th = threading.Thread(target=node.serve, args=(stop, lambda: 0.05 * next(ticks)))  # 0.05 s a tick
    th.start()
    try:
        with OperatorClient(node.endpoint, TOKEN, timeout_s=5.0) as c:
            assert c.set_turns(["L"])["state"] == "START"
            assert c.go(time_limit_s=50)["state"] == "EXPLORE"
            with pytest.raises(OperatorError) as e:
                c.go()
            assert e.value.code == "refused" and e.value.field == "cmd"
            with pytest.raises(OperatorError) as e:
                c.set_time_limit(0)
            assert e.value.field == "args.time_limit_s"
            assert c.stop()["state"] == "STOP" and c.resume()["state"] == "EXPLORE"
            assert c.estop()["state"] == "ESTOP"
            assert c.status()["turns_left"] == ["L"]
            c.subscribe(10.0)
            assert next(c.telemetry(timeout=5.0))["state"] == "ESTOP"
            with pytest.raises(OperatorError, match="no launch manager"):
                c.subsystems()
    finally:
        stop.set()
        th.join()


def test_a_client_that_stops_reading_never_blocks_the_robot(link):
    node, sm = link(token=None)
    node.cfg.max_outbuf_bytes = 16384
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window: it stalls sooner
    s.connect(tuple(node.server.address))
    f = s.makefile("rb")
    f.readline()  # hello
    s.sendall(pr.encode({"v": 1, "id": 1, "cmd": "subscribe", "args": {"rate_hz": 20.0}}))
    assert json.loads(f.readline())["ok"]  # ... and never reads again
    with OperatorClient(node.endpoint) as good:
        good.subscribe(20.0)
        k = 0
        while node.server.counters["telemetry_skipped"] == 0:  # until the stalled client's buffers fill
            k += 1
            assert k < 50_000, "telemetry was never skipped"
            node.tick(k / 20)
            assert good.next_telemetry(5.0)["t"] == k / 20  # the reading client gets every frame
        t0 = time.monotonic()
        for j in range(1, 31):  # a burst within the reading client's buffer
            node.tick((k + j) / 20)
        assert time.monotonic() - t0 < 2.0  # ticks do not wait for the stalled client
        good.ping()
        assert len(good.poll_telemetry()) == 30
        assert ok(call(node, good, (k + 31) / 20, "go"))["state"] == "EXPLORE"
    assert node.server.counters["telemetry_skipped"] >= 30
    s.close()


def test_clients_beyond_max_clients_are_refused_with_a_reply(link):
    node, sm = link(token=None)
    node.server.cfg.max_clients = 2
    with OperatorClient(node.endpoint) as a, OperatorClient(node.endpoint) as b:
        a.ping(), b.ping()
        with pytest.raises(LinkError, match="at most 2 clients"):
            OperatorClient(node.endpoint)
    with OperatorClient(node.endpoint) as c:
        assert c.ping()["robot"] == "robot1"


# ---------------------------------------------------------------- hostile frames and connections
def test_a_deeply_nested_frame_before_authentication_is_refused_and_stop_still_works(link):
    node, sm = link()
    s, f, hello = raw(node)
    s.sendall(b"[" * 32_000 + b"]" * 32_000 + b"\n")  # under max_frame_bytes
    rep = json.loads(f.readline())
    assert rep["error"]["code"] == "bad_frame" and "nests deeper" in rep["error"]["message"]
    s.sendall(b'{"v": 1, "id": 1, "cmd": "ping", "args": ' + b"{" * 20 + b"}" * 20 + b"}\n")
    assert json.loads(f.readline())["error"]["code"] == "bad_frame"
    s.close()
    assert node.server.alive
    with OperatorClient(node.endpoint, TOKEN) as c:
        assert ok(call(node, c, 1.0, "go"))["state"] == "EXPLORE"
        assert ok(call(node, c, 2.0, "stop"))["state"] == "STOP"
    assert pr.decode(b'{"v": 1, "note": "' + b"[" * 1000 + b'"}')["v"] == 1  # brackets in a string


def test_an_error_serving_one_connection_closes_it_alone_and_a_dead_server_thread_is_replaced(link):
    node, sm = link(token=None)

    class Fault(BaseException):  # what no handler expects
        pass

    def dispatch(req):
        if req.cmd == "resume":
            raise ValueError("a bug")
        if req.cmd == "return_to_base":
            raise Fault("the thread dies")
        real(req)

    real, node.server.dispatch = node.server.dispatch, dispatch
    s, f, _ = raw(node)
    s.sendall(pr.encode({"v": 1, "id": 1, "cmd": "resume"}))
    assert f.readline() == b""  # that connection is closed ...
    s.close()
    with OperatorClient(node.endpoint) as c:  # ... and the next one served
        assert ok(call(node, c, 1.0, "status"))["state"] == "START"
    assert node.server.counters["handler_errors"] == 1 and node.server.alive
    endpoint = node.endpoint
    s, f, _ = raw(node)
    s.sendall(pr.encode({"v": 1, "id": 2, "cmd": "return_to_base"}))
    assert f.readline() == b""
    s.close()
    until(lambda: not node.server.alive)
    assert "Fault" in node.server.failure
    with pytest.raises(OSError):  # a dead server closes its port: a launch manager's check fails
        socket.create_connection(tuple(node.server.address), timeout=2).close()
    node.tick(2.0)  # the node's watchdog serves the same port again
    assert node.server.alive and node.endpoint == endpoint and node.counters["link_restarts"] == 1
    with OperatorClient(node.endpoint) as c:
        assert ok(call(node, c, 3.0, "estop"))["state"] == "ESTOP"


def _pending(host: str, node: OperatorNode) -> socket.socket:
    s = socket.socket()
    s.bind((host, 0))
    s.connect(tuple(node.server.address))
    assert json.loads(s.makefile("rb").readline())["type"] == "hello"
    return s


def test_unauthenticated_connections_cannot_lock_the_operator_out(link):
    node, sm = link()
    cfg = node.server.cfg
    # One address holding many handshakes open keeps only the newest max_preauth_per_host of them.
    held = [_pending("127.0.0.2", node) for _ in range(cfg.max_clients + 4)]
    until(lambda: node.server.counters["preauth_evicted"] == len(held) - cfg.max_preauth_per_host)
    with OperatorClient(node.endpoint, TOKEN) as c:
        assert ok(call(node, c, 1.0, "status"))["state"] == "START"
    # Many addresses filling every slot: a new connection takes the place of a pending handshake.
    hosts = [f"127.0.0.{k}" for k in range(3, 3 + cfg.max_clients // cfg.max_preauth_per_host)]
    held += [_pending(h, node) for h in hosts for _ in range(cfg.max_preauth_per_host)]
    with OperatorClient(node.endpoint, TOKEN) as c:
        assert ok(call(node, c, 2.0, "go"))["state"] == "EXPLORE"
        with OperatorClient(node.endpoint, TOKEN) as c2:
            assert ok(call(node, c2, 3.0, "stop"))["state"] == "STOP"
    for s in held:
        s.close()
