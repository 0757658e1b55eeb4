"""Ouster OS-1 64 packet decoding and sweep assembly: throughput against the sensor's rate, and latency.

Ours: one ``np.frombuffer`` view per packet plus vectorised placement (SweepAssembler). Baseline: the
classic per-column / per-pixel ``struct.unpack_from`` decoder in pure Python, writing the same range
image. Both run on one core in this process on the same packets (OS-1 64 beam intrinsics, 1024x10,
real beam azimuth offsets and beam-origin offset); their images are checked equal. The sensor sends
640 packets/s at 1024x10 (1280 at 2048x10 or 1024x20). Latency: the time from the last packet of a
sweep to its LidarScan, in-process (``feed``) and through a UDP loopback socket into the OusterDriver.

Detector (``detector``): ms per frame of the artifact networks the robot runs, on one core, torch (the
stack's Segmenter: batch norms folded, channels_last) against ONNX Runtime's CPU provider on the same
exported network (``minequad artifacts export-onnx``): the same frames, warm, median over the frames.
``erfnet`` is the RGB-only ERFNet (today's robot: no Boson driver), ``lraspp`` the RGB + IR LR-ASPP (a
robot with a thermal camera); both paths' logits are checked equal first.

MBLink (``mblink``): command-to-motion through the mainboard's protocol on loopback. The driver
(:class:`MainboardDriver`) talks to the emulated mainboard (:class:`MainboardEmulator`) driving a
simulated Vision 60; the time from the stack's ``send_twist`` of a new twist to the mainboard applying
it (p50/p99 over step changes at random instants), and to the robot's measured body velocity covering
half the step (the gait's acceleration limit included). Baseline: a sender that transmits the latest
twist only at its loop rate (20 Hz, as Ghost's walking example does at 10 Hz), same messages, same
mainboard.

Prints one JSON object as its last line.
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import struct
import threading
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from minequad.backends.hardware import ouster
from minequad.backends.hardware.replay import metadata_doc, scan_to_packets
from minequad.messages import LidarScan

ALT = np.linspace(16.611, -16.611, 64)
AZ = np.tile([3.164, 1.055, -1.055, -3.164], 16)
SENSOR_PPS = {"1024x10": 640, "2048x10": 1280}


def make_sweeps(meta: ouster.OusterMetadata, n: int, rng: np.random.Generator) -> list[list[bytes]]:
    g = meta.geometry
    out = []
    for k in range(n):
        r = rng.uniform(0.8, 60.0, (64, meta.columns)).astype(np.float32)
        r[rng.random(r.shape) < 0.2] = 0
        stamps = k / meta.rate_hz + np.arange(meta.columns) * g.column_period_s
        scan = LidarScan(float(stamps[-1]), "lidar", r, np.zeros_like(r), stamps, g.elevations, g.azimuths)
        out.append(scan_to_packets(scan, meta, k, np.rint(stamps * 1e9).astype(np.int64)))
    return out


_HDR = struct.Struct("<QHHI")
_PX = struct.Struct("<IHHH")


def baseline_sweep(packets: list[bytes], meta: ouster.OusterMetadata) -> np.ndarray:
    """Per-column, per-pixel struct.unpack decoder into the same destaggered range image."""
    g = meta.geometry
    w, h = meta.columns, meta.beams
    img = np.zeros((h, w), np.float32)
    n = g.beam_origin_m
    col_bytes = ouster.column_bytes(h)
    rows, shift, cos_o = g.rows.tolist(), g.shift.tolist(), g.cos_origin.tolist()
    for pkt in packets:
        for c in range(16):
            base = c * col_bytes
            _ts, mid, _fid, _enc = _HDR.unpack_from(pkt, base)
            (status,) = struct.unpack_from("<I", pkt, base + 16 + 12 * h)
            if status != ouster.STATUS_VALID or mid >= w:
                continue
            for ch in range(h):
                rng_raw, _refl, _sig, _amb = _PX.unpack_from(pkt, base + 16 + 12 * ch)
                r = (rng_raw & ouster.RANGE_MASK) * 1e-3
                if r > 0:
                    s = r - n
                    r = (s * s + n * n + 2 * n * s * cos_o[ch]) ** 0.5
                col = mid + shift[ch]
                if 0 <= col < w:  # pixels past the sweep's seam are dropped, as in ours
                    img[rows[ch], col] = r
    return img


def ours_throughput(sweeps: list[list[bytes]], meta: ouster.OusterMetadata) -> tuple[float, list[float],
                                                                                      list[LidarScan]]:
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    scans: list[LidarScan] = []
    last_feed = []
    t0 = time.perf_counter()
    for pkts in sweeps:
        for pkt in pkts[:-1]:
            scans += asm.feed(ouster.decode_lidar_packet(pkt, meta.beams))
        a = time.perf_counter()
        scans += asm.feed(ouster.decode_lidar_packet(pkts[-1], meta.beams))
        last_feed.append(time.perf_counter() - a)
    dt = time.perf_counter() - t0
    return sum(len(p) for p in sweeps) / dt, last_feed, scans


def udp_latency(sweeps: list[list[bytes]], meta: ouster.OusterMetadata) -> list[float]:
    """Seconds from sending a sweep's last packet to the driver emitting its LidarScan."""
    got = threading.Event()
    t_emit: list[float] = []

    def emit(stream, msg):
        if stream == "lidar":
            t_emit.append(time.perf_counter())
            got.set()

    drv = ouster.OusterDriver(meta, time.monotonic, emit, bind="127.0.0.1", lidar_port=0, imu_port=0)
    drv.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lat = []
    sent = 0

    def wait_received(n: int) -> None:
        deadline = time.monotonic() + 2.0
        while drv.counters.lidar_packets < n and time.monotonic() < deadline:
            time.sleep(0.0001)

    try:
        for pkts in sweeps:
            got.clear()
            for pkt in pkts[:-1]:
                tx.sendto(pkt, ("127.0.0.1", drv.lidar_port))
                sent += 1
                wait_received(sent - 4)  # keep the loopback buffer from overflowing
            wait_received(sent)
            t_send = time.perf_counter()
            tx.sendto(pkts[-1], ("127.0.0.1", drv.lidar_port))
            sent += 1
            if got.wait(2.0):
                lat.append(t_emit[-1] - t_send)
    finally:
        tx.close()
        drv.close()
    return lat


def detector(n_frames: int = 20) -> dict[str, object]:
    """Torch vs ONNX Runtime, one thread each, ms per 336x192 frame (median of ``n_frames``, warm)."""
    import tempfile
    from pathlib import Path

    import torch

    from minequad.artifacts.config import DEFAULT_CHECKPOINT, SegmenterConfig
    from minequad.artifacts.onnx_export import export_model
    from minequad.artifacts.onnx_runtime import OrtSegmenter
    from minequad.artifacts.segment import Segmenter

    torch.set_num_threads(1)
    w, h = SegmenterConfig().size
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 90, (n_frames, h, w, 3), dtype=np.uint8)
    ir = rng.normal(13.0, 6.0, (n_frames, h, w)).astype(np.float32)
    out: dict[str, object] = {"frames": n_frames, "size": f"{w}x{h}", "threads": 1}
    with tempfile.TemporaryDirectory() as tmp:
        for name, variant in (("erfnet", "rgb"), ("lraspp", "rgb_ir")):
            path = export_model(DEFAULT_CHECKPOINT, variant, Path(tmp) / f"{variant}.onnx", (w, h))
            segs = {"torch": Segmenter(DEFAULT_CHECKPOINT, variant, threads=1),
                    "onnxruntime": OrtSegmenter(path, variant, threads=1, size=(w, h))}
            outs = {k: s.logits(rgb[0], ir[0]).cpu() for k, s in segs.items()}  # also the warm-up
            diff = float((outs["torch"] - outs["onnxruntime"]).abs().max())
            assert diff < 1e-3, f"{variant}: onnxruntime and torch differ by {diff}"  # timing the same net
            out[f"{name}_max_abs_logit_diff"] = float(f"{diff:.2e}")
            for k, s in segs.items():
                s.predict(rgb[1], ir[1])
                times = []
                for i in range(n_frames):
                    t0 = time.perf_counter()
                    s.predict(rgb[i], ir[i])
                    times.append(time.perf_counter() - t0)
                out[f"{name}_ms_{k}_1core"] = round(1e3 * statistics.median(times), 2)
            out[f"{name}_variant"] = variant
            out[f"{name}_device"] = str(segs["torch"].device)  # CUDA where the machine has it
            out[f"{name}_onnxruntime_provider"] = segs["onnxruntime"].providers[0]
    return out


def mblink(trials: int = 60) -> dict[str, object]:
    """Latency from a new twist at the stack to the emulated mainboard applying it (see the docstring)."""
    from minequad.backends.hardware.emulator import MainboardEmulator
    from minequad.backends.hardware.mblink import (
        MainboardConfig,
        MainboardDriver,
        MBLinkMap,
        mav,
        twist_packet,
    )
    from minequad.messages import Mode, Twist
    from minequad.runconfig import load_run_config
    from minequad.stack.robot import sim_backend

    be = sim_backend(load_run_config("stack", None, []), ["robot1"], None, "flat", streams=[])
    applied: list[tuple[float, float]] = []  # (monotonic time, vx) of each twist the mainboard applied

    class Recorder:  # the emulator's backend, recording what reaches the robot
        def __getattr__(self, name):
            return getattr(be, name)

        def send_twist(self, robot, tw):
            applied.append((time.monotonic(), tw.vx))
            be.send_twist(robot, tw)

    emu = MainboardEmulator(Recorder(), "robot1", port=0, telemetry_port=0, stand_time_s=0.3)
    lock, halt = threading.Lock(), threading.Event()
    vel: list[tuple[float, float]] = []

    def world() -> None:  # the mainboard's loop: 1 kHz, the simulated robot at wall time
        t0 = time.monotonic()
        while not halt.wait(0.001):
            t = time.monotonic() - t0
            with lock:
                emu.poll(t)
                be.advance(t)
                emu.send_telemetry(t)
                vel.append((time.monotonic(), be.state("robot1").twist.vx))

    th = threading.Thread(target=world, daemon=True)
    th.start()
    rng = np.random.default_rng(1)
    drv = MainboardDriver(MainboardConfig(host="127.0.0.1", command_port=emu.port, bind="127.0.0.1",
                                          telemetry_port=0, upstream_address=1))
    out: dict[str, object] = {}
    try:
        drv.start()
        drv.wait_ready(3.0)
        drv.set_mode(Mode.WALK)
        deadline = time.monotonic() + 5.0
        while drv.state().mode is not Mode.WALK and time.monotonic() < deadline:
            time.sleep(0.01)

        def trial_set(send) -> tuple[list[float], list[float]]:
            apply_ms, motion_ms = [], []
            for k in range(trials):
                v = 0.2 if k % 2 == 0 else 0.6
                time.sleep(float(rng.uniform(0.6, 0.8)))  # settle, and a random phase against the loops
                t_cmd = time.monotonic()
                send(v)
                while time.monotonic() - t_cmd < 1.5:
                    time.sleep(0.002)
                    hit = [t for t, x in applied[-200:] if t >= t_cmd and abs(x - v) < 1e-6]
                    if hit:
                        apply_ms.append(1e3 * (hit[0] - t_cmd))
                        break
                while time.monotonic() - t_cmd < 1.5:  # half of the 0.4 m/s step in the measured velocity
                    time.sleep(0.002)
                    moved = [t for t, x in vel[-500:] if t >= t_cmd and abs(x - v) <= 0.2]
                    if moved:
                        motion_ms.append(1e3 * (moved[0] - t_cmd))
                        break
            return apply_ms, motion_ms

        keep = {"v": 0.2, "run": True}

        def ours_hold() -> None:  # the stack's controller renewing the command at 50 Hz
            while keep["run"]:
                drv.command(Twist(keep["v"]))
                time.sleep(0.02)

        def ours_step(v: float) -> None:
            keep["v"] = v
            drv.command(Twist(v))

        hold = threading.Thread(target=ours_hold, daemon=True)
        hold.start()
        a, m = trial_set(ours_step)
        keep["run"] = False
        hold.join()
        # baseline: the same messages, sent only at a 20 Hz loop's ticks (the robot is still walking)
        m2 = mav(MBLinkMap())
        latest = {"v": 0.2}

        def loop() -> None:
            while keep["loop"]:
                sock.sendto(twist_packet(m2, MBLinkMap(), Twist(latest["v"]), 0), ("127.0.0.1", emu.port))
                time.sleep(0.05)

        keep["loop"] = True
        drv.close()  # its own sender off; the baseline reuses nothing of it but the address
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        base = threading.Thread(target=loop, daemon=True)
        base.start()
        b_a, b_m = trial_set(lambda v: latest.__setitem__("v", v))
        keep["loop"] = False
        base.join()
        sock.close()
        pct = lambda xs, q: round(float(np.percentile(xs, q)), 2) if xs else None  # noqa: E731
        out = {"trials": trials, "apply_ms_p50": pct(a, 50), "apply_ms_p99": pct(a, 99),
               "motion_ms_p50": pct(m, 50), "motion_ms_p99": pct(m, 99),
               "baseline_20hz_apply_ms_p50": pct(b_a, 50), "baseline_20hz_apply_ms_p99": pct(b_a, 99),
               "baseline_20hz_motion_ms_p50": pct(b_m, 50), "baseline_20hz_motion_ms_p99": pct(b_m, 99),
               "missed": trials - len(a), "baseline_missed": trials - len(b_a)}
    finally:
        halt.set()
        th.join()
        emu.close()
        be.close()
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    result: dict[str, object] = {}
    for mode, cols in (("1024x10", 1024), ("2048x10", 2048)):
        meta = ouster.parse_metadata(metadata_doc(np.deg2rad(ALT), cols, 10, AZ, 12.163), "bench")
        sweeps = make_sweeps(meta, 20 if cols == 1024 else 10, rng)
        pps, last_feed, scans = ours_throughput(sweeps, meta)
        nb = 2
        t0 = time.perf_counter()
        imgs = [baseline_sweep(p, meta) for p in sweeps[:nb]]
        base_pps = nb * len(sweeps[0]) / (time.perf_counter() - t0)
        for img, s in zip(imgs, scans, strict=False):
            np.testing.assert_allclose(img, s.ranges, atol=1e-5)  # the two decoders agree
        result[mode] = {
            "packets_per_s": round(pps),
            "sensor_packets_per_s": SENSOR_PPS[mode],
            "fraction_of_sensor_rate_one_core": round(pps / SENSOR_PPS[mode], 2),
            "baseline_struct_unpack_packets_per_s": round(base_pps),
            "baseline_fraction_of_sensor_rate": round(base_pps / SENSOR_PPS[mode], 3),
            "speedup_vs_baseline": round(pps / base_pps, 1),
            "cpu_share_at_sensor_rate": round(SENSOR_PPS[mode] / pps, 3),
            "assembly_latency_ms_median": round(1e3 * statistics.median(last_feed), 3),
        }
        if mode == "1024x10":
            lat = udp_latency(sweeps[:10], meta)
            result[mode]["udp_to_scan_latency_ms_median"] = round(1e3 * statistics.median(lat), 3)
            result[mode]["udp_to_scan_latency_ms_max"] = round(1e3 * max(lat), 3)
    result["detector"] = detector()
    result["mblink"] = mblink()
    print(json.dumps({"benchmark": "hardware", **result}))


if __name__ == "__main__":
    main()
