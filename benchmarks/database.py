"""Distributed database sync on real sockets (CurveZMQ over loopback TCP).

Measures, in one run:

- sync of 10k small rows unsigned and signed (Ed25519, every signature verified on arrival);
- sync of 1k / 10k / 50k mixed rows (small status/artifact records, pose
  graphs, ~50 kB keyframe PNGs) and of 10k small rows from a server running
  in its own process (``minequad db serve``) into a durable SQLite client:
  seconds (median of 3 runs, 1 for 50k: the machine is shared), rows/s, payload MB/s;
- bytes on the wire against payload bytes, counted by a TCP relay between
  the two (everything ZeroMQ and CurveZMQ send; TCP/IP headers excluded),
  and the channel's own frame-size sums;
- seeded cuts mid-transfer: how many rows each resume re-sends (the server
  counts every row it serves), for batch_rows=1 (default) and batch_rows=64;
- a naive baseline in the same run: a server that sends its whole table on
  every sync (still over CurveZMQ), over 10 rounds of a growing table;
  ``naive_ratio`` = naive wire bytes / ours;
- a bandwidth-limited link (``--link-kbps``, default 100 kB/s shared by two
  robots' channels): each robot holds a backlog of ~50 kB keyframes and a few
  artifacts (two written after the backlog, two more while it streams); the
  basestation syncs once a simulated second with a byte budget of bandwidth x dt.
  Simulated seconds until the first / every artifact arrives with priorities
  (artifacts 200, keyframes 50), with priorities but no preemption of the round
  in progress, and FIFO (every row the same priority: write order); bytes per
  simulated second achieved (channel frames and, through the relay, on the wire)
  against the budget.

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import zmq

from minequad.db import Channel, Database, DatabaseServer, make_row
from minequad.db import keys as dbkeys
from minequad.db.config import ChannelConfig
from minequad.db.linkproxy import LinkProxy
from minequad.db.row import DataType, decode

log = logging.getLogger("bench.database")


def keyframe_png(rng: np.random.Generator) -> bytes:
    """A ~50 kB PNG: a smooth range image with noise, like a keyframe's depth panorama."""
    x = np.linspace(0, 6 * np.pi, 256)
    base = (np.sin(x)[None, :] * np.cos(x[:128])[:, None] * 60 + 120).astype(np.int16)
    img = np.clip(base + rng.integers(-5, 6, base.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", cv2.merge([img, img // 2, 255 - img]))
    assert ok
    return buf.tobytes()


def make_rows(n: int, seed: int, mix: str, table: str = "robot1", signer=None):
    """Rows as a robot writes them: 90 % small, 8 % pose-graph-sized, 2 % keyframes (mix='mixed');
    signed by ``signer`` (the table owner's Ed25519 key) when given."""
    rng = random.Random(seed)
    nrng = np.random.default_rng(seed)
    pngs = [keyframe_png(nrng) for _ in range(8)] if mix != "small" else []
    rows, versions = [], {}
    for i in range(n):
        u = rng.random()
        if mix == "keyframe" or (mix == "mixed" and u < 0.02):
            feat, prio, dtype = "keyframe", 50, DataType.PNG
            data = pngs[i % len(pngs)][:-16] + rng.randbytes(16)  # distinct content, realistic size
        elif mix == "mixed" and u < 0.10:
            feat, prio, dtype = "pose_graph", 100, DataType.ARRAYS
            data = rng.randbytes(rng.randint(2000, 8000))
        else:
            feat, prio, dtype = rng.choice([("status", 150), ("artifact", 200), ("bluetooth", 180)]) + (
                DataType.JSON,)
            data = json.dumps({"i": i, "x": rng.random(), "pad": "p" * rng.randint(20, 200)}).encode()
        key = str(rng.randrange(50))
        v = versions[(feat, key)] = versions.get((feat, key), 0) + 1
        rows.append(make_row(table, feat, key, v, dtype, prio, float(i), data, signer=signer))
    return rows


def payload(rows) -> int:
    return sum(len(r.data) for r in rows)


def fill_file(path: Path, rows) -> None:
    db = Database(path, "robot1", synchronous="NORMAL")
    db.insert(rows)
    db.close()


# ------------------------------------------------------------------ a server in its own process
class ServerProcess:
    def __init__(self, tmp: Path, db_path: Path) -> None:
        cfg = tmp / f"serve_{db_path.stem}.yaml"
        cfg.write_text(f"node_id: robot1\npath: {db_path}\nkeys_dir: {tmp}/keys/robot1\n"
                       "link: {kind: always}\n")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "minequad.db.cli", "serve", "-c", str(cfg)],
                                     stdout=subprocess.PIPE, text=True, env=env)
        line = self.proc.stdout.readline()
        if not line.startswith("serving"):
            raise RuntimeError(f"server did not start: {line!r}")
        self.endpoint = line.split(" on ")[1].strip()

    def close(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(10)


def timed_sync(tmp: Path, keys, name: str, rows, cfg: ChannelConfig, repeats: int = 1,
               verify: bool = False) -> dict:
    """Sync ``rows`` from a server process into a fresh durable client, ``repeats`` times; the median run.
    ``verify``: the client checks every row's signature against the keyring (as every node does once
    its keyring holds signing keys)."""
    src = tmp / f"src_{name}.sqlite"
    if not src.exists():
        fill_file(src, rows)
    srv = ServerProcess(tmp, src)
    kb, ring = keys["basestation"]
    runs = []
    for i in range(repeats):
        dst = Database(tmp / f"dst_{name}_{cfg.batch_rows}_{i}.sqlite", "basestation",
                       verifier=ring.verifier if verify else None)
        ch = Channel(dst, "robot1", srv.endpoint, kb, ring.public("robot1"), cfg)
        ch.ping()  # connect and handshake before the clock starts
        st = ch.sync()
        runs.append((st.seconds, st, st.completed and len(dst) == len(rows)))
        ch.close()
        dst.close()
    srv.close()
    seconds, st, ok = sorted(runs, key=lambda r: r[0])[len(runs) // 2]
    mb = payload(rows) / 1e6
    return {"rows": len(rows), "seconds": round(seconds, 3), "runs_s": [round(r[0], 3) for r in runs],
            "rows_per_s": round(len(rows) / seconds), "payload_mb": round(mb, 2),
            "mb_per_s": round(mb / seconds, 1), "requests": st.requests,
            "channel_bytes": st.bytes_sent + st.bytes_recv, "complete": all(r[2] for r in runs)}


# ------------------------------------------------------------------ in-process measurements
def wire_sync(keys, rows, cfg: ChannelConfig) -> dict:
    """One sync through the counting relay: wire bytes vs payload."""
    kb, ring = keys["basestation"]
    kr, _ = keys["robot1"]
    src = Database(None, "robot1")
    src.insert(rows)
    with DatabaseServer(src, kr, ring) as srv, LinkProxy(srv.endpoint) as px:
        ch = Channel(Database(None, "basestation"), "robot1", px.endpoint, kb, ring.public("robot1"), cfg)
        ch.ping()
        before = px.bytes_total
        st = ch.sync()
        ch.close()
        wire = px.bytes_total - before
    p = payload(rows)
    return {"rows": len(rows), "payload_bytes": p, "wire_bytes": wire,
            "channel_bytes": st.bytes_sent + st.bytes_recv,
            "overhead_pct": round(100 * (wire - p) / p, 2), "complete": st.completed}


def resume_under_cuts(keys, rows, cfg: ChannelConfig, n_cuts: int, seed: int) -> dict:
    """Cut the link at seeded byte offsets; count what each resume re-sends."""
    kb, ring = keys["basestation"]
    kr, _ = keys["robot1"]
    src = Database(None, "robot1")
    src.insert(rows)
    with DatabaseServer(src, kr, ring) as srv:
        with LinkProxy(srv.endpoint) as px:  # the clean transfer's size, to place the cuts inside it
            ch = Channel(Database(None, "basestation"), "robot1", px.endpoint, kb, ring.public("robot1"), cfg)
            ch.sync()
            ch.close()
            total = px.bytes_total
        srv._served.clear()
        rng = random.Random(seed)
        offsets = sorted(rng.sample(range(1, total), n_cuts))
        dst = Database(None, "basestation")
        one_try = cfg.model_copy(update={"retries": 1, "timeout_s": 0.5})
        per_cut, prev, syncs = [], 0, 0
        with LinkProxy(srv.endpoint) as px:
            ch = Channel(dst, "robot1", px.endpoint, kb, ring.public("robot1"), one_try)
            px.cut_at(offsets)
            t0 = time.perf_counter()
            while syncs < 10 * n_cuts:
                st = ch.sync()
                syncs += 1
                now = srv.counters()["rows_resent"]
                per_cut.append(now - prev)
                prev = now
                if st.completed:
                    break
            seconds = time.perf_counter() - t0
            ch.close()
            cuts = px.cuts
        identical = dst.hashes() == src.hashes() and all(dst.raw(h) == src.raw(h) for h in src.hashes())
    return {"cuts": cuts, "syncs": syncs, "resent_total": prev, "resent_max_per_resume": max(per_cut),
            "identical": identical, "seconds": round(seconds, 2)}


class NaiveServer:
    """Baseline: every sync request is answered with the whole table (CurveZMQ REP, same framing)."""

    def __init__(self, db: Database, keys) -> None:
        self.db = db
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.REP)
        self.sock.curve_server = True
        self.sock.curve_publickey, self.sock.curve_secretkey = keys.public, keys.secret
        self.port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.endpoint = f"tcp://127.0.0.1:{self.port}"
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.sock.poll(50):
                self.sock.recv_multipart()
                self.sock.send_multipart([self.db.raw(h) for h in sorted(self.db.hashes(), key=self.db.seq)])

    def close(self) -> None:
        self._stop.set()
        self._t.join()
        self.sock.close(0)
        self.ctx.term()


def naive_vs_ours(keys, rows, rounds: int) -> dict:
    """The table grows by len(rows)/rounds between syncs; both clients sync after each growth step."""
    kb, ring = keys["basestation"]
    kr, _ = keys["robot1"]
    src = Database(None, "robot1")
    step = len(rows) // rounds
    ours_db, naive_db = Database(None, "basestation"), Database(None, "basestation")
    with DatabaseServer(src, kr, ring) as srv, LinkProxy(srv.endpoint) as px:
        naive = NaiveServer(src, kr)
        with LinkProxy(naive.endpoint) as npx:
            ch = Channel(ours_db, "robot1", px.endpoint, kb, ring.public("robot1"))
            ctx = zmq.Context.instance()
            req = ctx.socket(zmq.REQ)
            req.curve_serverkey, req.curve_publickey, req.curve_secretkey = kr.public, kb.public, kb.secret
            req.linger = 0
            req.connect(npx.endpoint)
            for r in range(rounds):
                src.insert(rows[r * step:(r + 1) * step])
                assert ch.sync().completed
                req.send(b"ALL")
                got = [decode(raw) for raw in req.recv_multipart()]
                naive_db.insert([g for g in got if g.hash not in naive_db], source="robot1")
            req.close(0)
            ch.close()
            ours, naive_bytes = px.bytes_total, npx.bytes_total
        naive.close()
    assert ours_db.hashes() == naive_db.hashes() == src.hashes()
    return {"rounds": rounds, "rows": len(src), "ours_wire_bytes": ours, "naive_wire_bytes": naive_bytes,
            "naive_ratio": round(naive_bytes / ours, 2)}


def bandwidth_limited(keys, link_bps: float, n_keyframes: int, mode: str, dt: float = 1.0,
                      mid_at: float = 8.0) -> dict:
    """Two robots' backlogs over one link of ``link_bps`` bit/s (each channel gets half), in simulated time.

    ``mode``: "priorities" | "no_preempt" | "fifo" (every row priority 100: the order they were written).
    """
    kb, ring = keys["basestation"]
    robots = ("robot1", "robot2")
    fifo = mode == "fifo"
    cfg = ChannelConfig(preempt=mode != "no_preempt")
    nrng = np.random.default_rng(11)
    pngs = [keyframe_png(nrng) for _ in range(4)]
    base = Database(None, "basestation")
    srcs, servers, proxies, chans, arts = {}, [], [], {}, {}
    try:
        for k, name in enumerate(robots):
            db = srcs[name] = Database(None, name)
            rng = random.Random(20 + k)
            for i in range(n_keyframes):
                db.put("keyframe", pngs[i % 4][:-16] + rng.randbytes(16), key=str(i), dtype=DataType.PNG,
                       priority=100 if fifo else 50, stamp=float(i))
            for j in range(2):  # reported before the link came up, after the keyframes in write order
                data = json.dumps({"id": f"{name}/a{j}", "type": "survivor"}).encode()
                row = db.put("artifact", data, key=f"{name}/a{j}", dtype=DataType.JSON,
                             priority=100 if fifo else 200, stamp=0.0)
                arts[row.hash] = (0.0, None)
            kr, _ = keys[name]
            srv = DatabaseServer(db, kr, ring).start()
            servers.append(srv)
            px = LinkProxy(srv.endpoint).start()
            proxies.append(px)
            chans[name] = Channel(base, name, px.endpoint, kb, ring.public(name), cfg)
            chans[name].ping()  # the handshake before the clock starts, like a link that was up before
        budget = link_bps / 8.0 * dt / len(robots)
        wire0 = sum(px.bytes_total for px in proxies)
        t, full_rounds, full_bytes, wire_full = 0.0, 0, 0, 0
        done = dict.fromkeys(robots, False)
        excess = dict.fromkeys(robots, 0.0)  # running bytes moved minus running budget, per channel
        worst = 0.0
        w0 = time.perf_counter()
        while not all(done.values()) and t < 100 * n_keyframes:
            if abs(t - mid_at) < 1e-9:  # detected while the backlog streams
                for name in robots:
                    row = srcs[name].put("artifact", json.dumps({"id": f"{name}/a9"}).encode(),
                                         key=f"{name}/a9", dtype=DataType.JSON,
                                         priority=100 if fifo else 200, stamp=t)
                    arts[row.hash] = (t, None)
            wire_before = sum(px.bytes_total for px in proxies)
            moved, exhausted = 0, True
            for name in robots:
                st = chans[name].step(budget)
                moved += st.bytes_sent + st.bytes_recv
                excess[name] += st.bytes_sent + st.bytes_recv - budget
                worst = max(worst, excess[name])
                done[name] = st.completed and len(srcs[name].hashes() - base.hashes()) == 0
                exhausted &= not st.completed
            t += dt
            if exhausted:  # both channels ran out of budget: what the link carried in a full round
                full_rounds += 1
                full_bytes += moved
                wire_full += sum(px.bytes_total for px in proxies) - wire_before
            for h, (written, got) in arts.items():
                if got is None and h in base:
                    arts[h] = (written, t)
        wall = time.perf_counter() - w0
        wire = sum(px.bytes_total for px in proxies) - wire0
    finally:
        for c in chans.values():
            c.close()
        for px in proxies:
            px.stop()
        for srv in servers:
            srv.stop()
    early = [got for w, got in arts.values() if w == 0.0]
    mid = [got - w for w, got in arts.values() if w > 0.0]
    link_Bps = link_bps / 8.0
    return {"mode": mode, "keyframes_per_robot": n_keyframes, "link_kB_per_s": round(link_Bps / 1e3, 1),
            "first_artifact_s": min(early), "every_artifact_s": max(got for _, got in arts.values()),
            "mid_sync_artifact_latency_s": max(mid), "everything_s": t,
            "channel_B_per_s_full_rounds": round(full_bytes / (full_rounds * dt)) if full_rounds else None,
            "wire_B_per_s_full_rounds": round(wire_full / (full_rounds * dt)) if full_rounds else None,
            "budget_B_per_s": round(link_Bps), "wire_bytes": wire, "wall_s": round(wall, 2),
            # the most any channel was ever ahead of its running budget (bound: one request, here a row)
            "ahead_of_budget_max_bytes": round(worst), "largest_row_bytes": max(
                len(r.data) for db in srcs.values() for r in db.list()),
            "identical": all(srcs[n].hashes() <= base.hashes() for n in robots)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--big", type=int, default=50_000, help="size of the largest sync")
    ap.add_argument("--cuts", type=int, default=100)
    ap.add_argument("--link-kbps", type=float, default=800.0, help="bandwidth-limited link, kbit/s")
    ap.add_argument("--keyframes", type=int, default=20, help="keyframe backlog per robot (~50 kB each)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out: dict = {"machine": f"{os.cpu_count()} cores, loopback TCP, CurveZMQ"}
    with tempfile.TemporaryDirectory(prefix="mq_db_bench_") as d:
        tmp = Path(d)
        dbkeys.generate(["basestation", "robot1", "robot2"], tmp / "keys")
        keys = {n: dbkeys.load(tmp / "keys" / n, n) for n in ("basestation", "robot1", "robot2")}
        default = ChannelConfig()
        batched = ChannelConfig(batch_rows=64)

        small = make_rows(10_000, 1, "small")
        out["sync_small_10k"] = timed_sync(tmp, keys, "small10k", small, default, repeats=3)
        out["sync_small_10k_batched"] = timed_sync(tmp, keys, "small10k", small, batched, repeats=3)
        # the same rows signed by robot1 (64 bytes more each), every signature checked on arrival
        signed = make_rows(10_000, 1, "small", signer=keys["robot1"][0].signer)
        out["sync_small_10k_signed"] = timed_sync(tmp, keys, "small10k_signed", signed, default, repeats=3,
                                                  verify=True)
        out["sync_small_10k_signed_batched"] = timed_sync(tmp, keys, "small10k_signed", signed, batched,
                                                          repeats=3, verify=True)
        for n in (1000, 10_000, args.big):
            rows = make_rows(n, 2, "mixed")
            out[f"sync_mixed_{n}"] = timed_sync(tmp, keys, f"mixed{n}", rows, default,
                                                repeats=3 if n <= 10_000 else 1)
            print(json.dumps({f"sync_mixed_{n}": out[f"sync_mixed_{n}"]}), flush=True)

        kf = make_rows(200, 3, "keyframe")
        out["wire_keyframe"] = wire_sync(keys, kf, default)
        out["wire_small_10k"] = wire_sync(keys, small, default)
        out["wire_small_10k_batched"] = wire_sync(keys, small, batched)
        out["wire_mixed_10k"] = wire_sync(keys, make_rows(10_000, 2, "mixed"), default)

        cut_rows = make_rows(2000, 4, "mixed")
        out["resume"] = resume_under_cuts(keys, cut_rows, default, args.cuts, seed=7)
        out["resume_batched"] = resume_under_cuts(keys, cut_rows, batched, args.cuts, seed=7)
        out["naive"] = naive_vs_ours(keys, make_rows(2000, 5, "mixed"), rounds=10)
        for mode in ("priorities", "no_preempt", "fifo"):
            out[f"radio_{mode}"] = bandwidth_limited(keys, args.link_kbps * 1e3, args.keyframes, mode)
            print(json.dumps({f"radio_{mode}": out[f"radio_{mode}"]}), flush=True)

    summary = {
        "sync_10k_s": out["sync_small_10k"]["seconds"],
        "sync_10k_batched_s": out["sync_small_10k_batched"]["seconds"],
        "sync_10k_signed_s": out["sync_small_10k_signed"]["seconds"],
        "sync_10k_signed_batched_s": out["sync_small_10k_signed_batched"]["seconds"],
        "sync_mixed_10k_s": out["sync_mixed_10000"]["seconds"],
        f"sync_mixed_{args.big // 1000}k_s": out[f"sync_mixed_{args.big}"]["seconds"],
        f"sync_mixed_{args.big // 1000}k_mb_per_s": out[f"sync_mixed_{args.big}"]["mb_per_s"],
        "resume_resent_max": out["resume"]["resent_max_per_resume"],
        "resume_resent_max_batched": out["resume_batched"]["resent_max_per_resume"],
        "resume_identical": out["resume"]["identical"] and out["resume_batched"]["identical"],
        "overhead_pct_keyframe": out["wire_keyframe"]["overhead_pct"],
        "overhead_pct_small": out["wire_small_10k"]["overhead_pct"],
        "overhead_pct_small_batched": out["wire_small_10k_batched"]["overhead_pct"],
        "naive_ratio": out["naive"]["naive_ratio"],
        "radio_first_artifact_s": out["radio_priorities"]["first_artifact_s"],
        "radio_first_artifact_s_fifo": out["radio_fifo"]["first_artifact_s"],
        "radio_mid_sync_artifact_latency_s": out["radio_priorities"]["mid_sync_artifact_latency_s"],
        "radio_mid_sync_artifact_latency_s_no_preempt":
            out["radio_no_preempt"]["mid_sync_artifact_latency_s"],
        "radio_mid_sync_artifact_latency_s_fifo": out["radio_fifo"]["mid_sync_artifact_latency_s"],
        "radio_everything_s": out["radio_priorities"]["everything_s"],
        "radio_everything_s_fifo": out["radio_fifo"]["everything_s"],
        "radio_budget_B_per_s": out["radio_priorities"]["budget_B_per_s"],
        "radio_channel_B_per_s": out["radio_priorities"]["channel_B_per_s_full_rounds"],
        "radio_wire_B_per_s": out["radio_priorities"]["wire_B_per_s_full_rounds"],
        "radio_ahead_of_budget_max_bytes": out["radio_priorities"]["ahead_of_budget_max_bytes"],
        "radio_largest_row_bytes": out["radio_priorities"]["largest_row_bytes"],
        "targets": {"sync_10k_s": 2.0, "resume_resent_max": 1, "overhead_pct_keyframe": 10.0},
    }
    print(json.dumps(out, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
