"""On-robot stack benchmark: can the perception-only stack keep up with the OS-1 on the wall clock?

A ray-cast traverse of a rough tunnel is sent as OS-1 UDP packets at the sensor's own pace to a
HardwareBackend on loopback. Measured per sweep: the latency from the sweep's last column (on the
backend's clock) to the moment the mapper has processed it and published its pose, and how many
sweeps got mapped. Ours: the whole RobotStack (mapper, database writers into SQLite, operator link,
status rows). Baseline in the same run: the MappingNode alone on the same backend and feed, so the
difference is what the rest of the stack costs. Target: p95 latency under one sweep period (100 ms
at 10 Hz), i.e. the stack keeps up in real time.

    python benchmarks/stack.py [--quick] [--beams 64 --columns 1024]
"""

# ruff: noqa: E402
from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from minequad.backends.hardware import HardwareBackend, HardwareConfig
from minequad.backends.hardware.ouster import parse_metadata
from minequad.backends.hardware.replay import imu_packet, metadata_doc, scan_to_packets, send_paced
from minequad.mapping import synthetic as sy
from minequad.mapping.node import MappingNode
from minequad.runconfig import RunConfig
from minequad.runtime import Bus, Executor
from minequad.sensors.lidar import LidarConfig
from minequad.stack.stack import RobotStack


def feed(tmp: Path, beams: int, columns: int, duration_s: float, speed_mps: float = 1.5):
    cl = np.array([[0.0, 0, 0], [40, 0, 0]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=5))
    lidar = LidarConfig(beams=beams, columns=columns)
    frames = list(sy.simulate(sy.Traverse(cl, speed_mps), caster, refl, duration_s, lidar=lidar, seed=1))
    doc = metadata_doc(frames[0].scan.elevations, columns, 10)
    (tmp / "os1.json").write_text(json.dumps(doc))
    meta = parse_metadata(doc)
    events = []
    for k, fr in enumerate(frames):
        stamps = np.rint(fr.scan.column_stamps * 1e9).astype(np.int64)
        for i, pkt in enumerate(scan_to_packets(fr.scan, meta, k, stamps)):
            events.append((float(fr.scan.column_stamps[min(16 * i + 15, columns - 1)]), 1, "lidar", pkt))
        for x in fr.imu:
            events.append((x.stamp, 0, "imu", imu_packet(int(round(x.stamp * 1e9)), x.angular_velocity,
                                                          x.linear_acceleration)))
    events.sort(key=lambda e: (e[0], e[1]))
    return events, len(frames)


def hardware(tmp: Path) -> HardwareBackend:
    cfg = HardwareConfig(missing_streams="warn")
    cfg.hc05.enabled = cfg.zed.enabled = False
    o = cfg.ouster
    o.metadata, o.bind, o.lidar_port, o.imu_port = tmp / "os1.json", "127.0.0.1", 0, 0
    return HardwareBackend(cfg, wait=False)


def play(events, drv, halt: threading.Event) -> threading.Thread:
    """Send the (time, order, kind, packet) events to the driver's ports at the sensor's own pace."""
    packets = [(t, kind, pkt) for t, _, kind, pkt in events]
    th = threading.Thread(target=send_paced, args=(packets, "127.0.0.1", drv.lidar_port, drv.imu_port),
                          kwargs={"stop": halt}, daemon=True)
    th.start()
    return th


def run(mode: str, tmp: Path, events, duration_s: float) -> dict:
    be = hardware(tmp)
    stack = None
    if mode == "stack":
        stack = RobotStack(be, RunConfig(), db_path=tmp / f"{mode}.sqlite")
        ex, mapper = stack.executor, stack.nodes.mapper
    else:
        ex = Executor(be)
        mapper = MappingNode(be, "robot1", Bus(), None, be.extrinsics("robot1")["lidar"].matrix())
        ex.add(mapper)
    lat: list[float] = []

    def on_lidar(scan):  # subscribed after the mapper: runs once it has processed the sweep
        lat.append(be.clock.now() - float(scan.column_stamps[-1]))

    be.subscribe("robot1", "lidar", on_lidar)
    halt = threading.Event()
    th = play(events, be.drivers["ouster"], halt)
    c0 = time.process_time()
    try:
        be.wait_ready()
        end = be.clock.now() + duration_s + 1.0
        while be.clock.now() < end:
            ex.run_until(be.clock.now() + 0.1)
    finally:
        halt.set()
        th.join()
        cpu = time.process_time() - c0
        out: dict = {"keyframes": len(mapper.mapper.keyframes)}
        if stack is not None:
            out["rows"] = len(stack.db)
            stack.close()
        else:
            be.close()
    a = np.asarray(lat) * 1e3
    out.update(
        sweeps_mapped=len(lat),
        latency_p50_ms=round(float(np.percentile(a, 50)), 1) if len(a) else None,
        latency_p95_ms=round(float(np.percentile(a, 95)), 1) if len(a) else None,
        latency_max_ms=round(float(a.max()), 1) if len(a) else None,
        cpu_s=round(cpu, 2),
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--beams", type=int, default=64)
    ap.add_argument("--columns", type=int, default=1024, choices=[512, 1024, 2048])
    args = ap.parse_args()
    duration = 4.0 if args.quick else 12.0
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        events, sweeps = feed(tmp, args.beams, args.columns, duration)
        # Warm-up: the first sweeps compile the mapper's kernels (numba); neither measured run pays it.
        run("mapper", tmp, [e for e in events if e[0] < events[0][0] + 1.5], 1.5)
        ours = run("stack", tmp, events, duration)
        base = run("mapper", tmp, events, duration)
    result = {
        "benchmark": "stack",
        "lidar": f"{args.beams}x{args.columns}@10Hz",
        "sweeps_sent": sweeps,
        "stack": ours,
        "baseline_mapper_only": base,
        "target_p95_latency_ms": 100.0,
        "keeps_up": bool(ours["latency_p95_ms"] is not None and ours["latency_p95_ms"] < 100.0
                         and ours["sweeps_mapped"] >= sweeps - 2),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
