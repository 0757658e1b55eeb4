"""Operator link and launch manager benchmark (paper Sec. II-B); prints one JSON object last.

- Command round trip over loopback TCP (HMAC-authenticated, sealed frames) to an OperatorNode whose
  loop ticks when a command arrives, p50/p99, against two baselines doing the same work: a fresh
  TCP connection (and authentication) per command, and ZeroMQ REQ/REP with a server thread applying
  the command to a StateMachine directly.
- Telemetry sustained with N clients subscribed at the node's full rate.
- Launch manager: failure detection (SIGKILL -> exit seen) and restart (-> new process up) latency,
  against a supervisor polling ``Popen.poll()`` at the manager's own poll rate.

    python benchmarks/operator_link.py [--quick]
"""

# ruff: noqa: E402
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import zmq

from minequad.exploration.state_machine import StateMachine
from minequad.launch import LaunchConfig, LaunchManager
from minequad.operator import OperatorClient, OperatorConfig, OperatorNode

TOKEN = "benchmark-token-0123456789abcdef"


def pct(xs: list[float]) -> dict:
    a = np.asarray(xs) * 1e3
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "n": len(xs),
    }


class Ticking:
    """An OperatorNode on its own wall-clock loop, as `minequad launch run` runs one."""

    def __init__(self, cfg: OperatorConfig, **kw) -> None:
        self.sm = StateMachine(600.0)
        self.node = OperatorNode("robot1", self.sm, None, cfg, **kw)
        self.stop = threading.Event()
        self.ticks: list[float] = []
        self.thread = threading.Thread(target=self._loop)
        self.thread.start()

    def _loop(self) -> None:
        period = 1.0 / self.node.rate_hz
        next_t = time.monotonic()
        while not self.stop.is_set():
            self.node.wait(max(0.0, next_t - time.monotonic()))
            now = time.monotonic()
            c0 = time.thread_time()
            self.node.tick(now)
            self.ticks.append(time.thread_time() - c0)
            if now >= next_t:
                next_t += period

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.node.close()


def bench_commands(n: int) -> dict:
    t = Ticking(OperatorConfig(token=TOKEN))
    out = {}
    try:
        with OperatorClient(t.node.endpoint, TOKEN) as c:
            for _ in range(50):
                c.ping()
            lat = []
            for i in range(n):
                t0 = time.perf_counter()
                c.set_time_limit(600.0 + i % 7)
                lat.append(time.perf_counter() - t0)
            out["persistent_set_time_limit"] = pct(lat)
            lat = []
            for _ in range(n):
                t0 = time.perf_counter()
                c.status()
                lat.append(time.perf_counter() - t0)
            out["persistent_status"] = pct(lat)
            lat = []
            for _ in range(n):
                t0 = time.perf_counter()
                c.ping()
                lat.append(time.perf_counter() - t0)
            out["persistent_ping_link_only"] = pct(lat)
        lat = []
        for i in range(max(50, n // 10)):
            t0 = time.perf_counter()
            with OperatorClient(t.node.endpoint, TOKEN) as c:
                c.set_time_limit(600.0 + i % 7)
            lat.append(time.perf_counter() - t0)
        out["baseline_fresh_connection_per_command"] = pct(lat)
    finally:
        t.close()
    # ZeroMQ REQ/REP peer: JSON request, the server thread applies it to a StateMachine at once.
    ctx = zmq.Context()
    rep = ctx.socket(zmq.REP)
    port = rep.bind_to_random_port("tcp://127.0.0.1")
    sm = StateMachine(600.0)

    def serve() -> None:
        while True:
            msg = rep.recv_json()
            if msg.get("cmd") == "quit":
                rep.send_json({"ok": True})
                return
            sm.set_time_limit(time.monotonic(), msg["args"]["time_limit_s"])
            rep.send_json({"ok": True, "result": {"state": sm.state.value}})

    th = threading.Thread(target=serve)
    th.start()
    req = ctx.socket(zmq.REQ)
    req.connect(f"tcp://127.0.0.1:{port}")
    lat = []
    for i in range(n):
        t0 = time.perf_counter()
        req.send_json({"v": 1, "id": i, "cmd": "set_time_limit", "args": {"time_limit_s": 600.0 + i % 7}})
        req.recv_json()
        lat.append(time.perf_counter() - t0)
    req.send_json({"cmd": "quit"})
    req.recv_json()
    th.join()
    req.close()
    rep.close()
    ctx.term()
    out["baseline_zmq_req_rep_unauthenticated"] = pct(lat)
    return out


def bench_telemetry(clients: list[int], seconds: float, rate_hz: float) -> dict:
    out = {}
    for n in clients:
        t = Ticking(OperatorConfig(token=TOKEN, rate_hz=rate_hz, telemetry_max_hz=rate_hz))
        try:
            cs = [OperatorClient(t.node.endpoint, TOKEN) for _ in range(n)]
            for c in cs:
                c.subscribe(rate_hz)
            for c in cs:
                c.next_telemetry(5.0)
                c.poll_telemetry()
            t.ticks.clear()
            t0 = time.monotonic()
            time.sleep(seconds)
            got = [len(c.poll_telemetry()) for c in cs]
            dt = time.monotonic() - t0
            tick_ms = 1e3 * float(np.mean(t.ticks)) if t.ticks else 0.0
            for c in cs:
                c.close()
        finally:
            t.close()
        out[f"{n}_clients"] = {
            "subscribed_hz": rate_hz,
            "received_hz_min": round(min(got) / dt, 2),
            "received_hz_mean": round(float(np.mean(got)) / dt, 2),
            "tick_cpu_ms": round(tick_ms, 3),
        }
    return out


CHILD = "import time\nprint('up', flush=True)\nwhile True: time.sleep(0.05)"


def bench_launch(reps: int, poll_hz: float) -> dict:
    tmp = tempfile.mkdtemp(prefix="minequad-bench-launch-")
    cfg = LaunchConfig.model_validate(
        {
            "log_dir": tmp,
            "poll_hz": poll_hz,
            "subsystems": [
                {
                    "name": "child",
                    "command": ["{python}", "-c", CHILD],
                    "restart": "always",
                    "backoff": {"initial_s": 0.0, "factor": 1.0, "max_s": 0.0},
                }
            ],
        }
    )
    detect, restart = [], []
    with LaunchManager(cfg) as m:
        m.start_all()
        st = m.wait_for("child", lambda s: s["state"] == "running" and s["tail"][-1:] == ["up"], 30)
        for _ in range(reps):
            pid = st["pid"]
            n_events = len(m.events)
            t0 = time.time()
            os.kill(pid, signal.SIGKILL)
            st = m.wait_for(
                "child", lambda s, p=pid: s["pid"] not in (None, p) and s["tail"][-1:] == ["up"], 30
            )
            t1 = time.time()
            seen = next(e[0] for e in list(m.events)[n_events:] if "killed by SIGKILL" in e[2])
            detect.append(seen - t0)
            restart.append(t1 - t0)
    # Baseline: a supervisor thread polling Popen.poll() at the same rate, restarting at once; the
    # kill comes at a random phase of its poll period.
    base_detect, base_restart = [], []
    rng = np.random.default_rng(0)
    period = 1.0 / poll_hz
    box: dict = {"p": subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)}
    box["p"].stdout.readline()
    done = threading.Event()
    restarted = threading.Event()

    def poller() -> None:
        while not done.is_set():
            time.sleep(period)
            if box["p"].poll() is not None:
                box["seen"] = time.time()
                q = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)
                q.stdout.readline()
                box["p"], box["up"] = q, time.time()
                restarted.set()

    th = threading.Thread(target=poller)
    th.start()
    for _ in range(reps):
        time.sleep(float(rng.uniform(0, period)))
        restarted.clear()
        t0 = time.time()
        box["p"].kill()
        restarted.wait(30)
        base_detect.append(box["seen"] - t0)
        base_restart.append(box["up"] - t0)
    done.set()
    th.join()
    box["p"].kill()
    box["p"].wait()
    return {
        "detect": pct(detect),
        "restart_to_up": pct(restart),
        "baseline_poll_detect": pct(base_detect),
        "baseline_poll_restart_to_up": pct(base_restart),
        "poll_hz": poll_hz,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    n = 300 if a.quick else 2000
    t0 = time.perf_counter()
    res = {"commands": bench_commands(n)}
    print(json.dumps(res["commands"]), flush=True)
    res["telemetry"] = bench_telemetry([1, 8, 16], 1.0 if a.quick else 3.0, 50.0)
    print(json.dumps(res["telemetry"]), flush=True)
    res["launch"] = bench_launch(5 if a.quick else 20, 10.0)
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    c = res["commands"]
    res["summary"] = {
        "rtt_p50_ms": c["persistent_set_time_limit"]["p50_ms"],
        "rtt_p99_ms": c["persistent_set_time_limit"]["p99_ms"],
        "baseline_fresh_conn_p50_ms": c["baseline_fresh_connection_per_command"]["p50_ms"],
        "baseline_zmq_p50_ms": c["baseline_zmq_req_rep_unauthenticated"]["p50_ms"],
        "telemetry_16_clients_min_hz": res["telemetry"]["16_clients"]["received_hz_min"],
        "detect_p50_ms": res["launch"]["detect"]["p50_ms"],
        "baseline_poll_detect_p50_ms": res["launch"]["baseline_poll_detect"]["p50_ms"],
        "restart_p50_ms": res["launch"]["restart_to_up"]["p50_ms"],
    }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
