"""FLIR Boson: the serial frame (CRC, escapes) against FLIR's SDK rule, a control round trip over a
real pseudo-terminal with the device emulator, Y16 frames to ThermalImage, the simulator's counts, and
raw Y16 streams: a recording, and the emulator's FIFO fed with simulated images up to the backend."""

from __future__ import annotations

import os
import struct
import threading
import time

import numpy as np
import pytest

from minequad.backends.hardware import boson
from minequad.backends.hardware.boson import (
    FFC,
    FPA_TEMPERATURE,
    BosonCalibrationConfig,
    BosonConfig,
    BosonControl,
    BosonError,
    FrameReader,
    decode_frame,
    encode_frame,
)
from minequad.backends.hardware.emulator import BosonEmulator, y16_frame
from minequad.errors import UserError
from minequad.messages import CameraIntrinsics, ThermalCalibration, ThermalImage


def sdk_crc(data: bytes, crc: int = 0x1D0F) -> int:
    """FLIR's ``ByteCRC16`` loop (Boson SDK FLR_SLP), table built from the CCITT polynomial 0x1021:
    an implementation independent of binascii."""
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021 if c & 0x8000 else c << 1) & 0xFFFF
        table.append(c)
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def test_crc_is_ccitt_with_flirs_init():
    assert boson.crc16(b"123456789") == 0xE5CC  # the catalogued check value of CRC-16/AUG-CCITT
    assert sdk_crc(b"123456789") == 0xE5CC
    rng = np.random.default_rng(0)
    for n in (1, 13, 200):
        data = rng.integers(0, 256, n).astype(np.uint8).tobytes()
        assert boson.crc16(data) == sdk_crc(data)


def test_command_frame_worked_example():
    # FPA temperature, sequence 1: marker, channel 0, seq, function id, 0xFFFFFFFF, CRC over channel..status
    body = bytes.fromhex("00 00000001 00050030 FFFFFFFF")
    crc = sdk_crc(body)
    assert crc == 0x4966
    assert encode_frame(1, FPA_TEMPERATURE) == bytes.fromhex("8E") + body + crc.to_bytes(2, "big") + b"\xAE"
    assert encode_frame(1, FPA_TEMPERATURE).hex() == "8e000000000100050030ffffffff4966ae"
    p = decode_frame(encode_frame(1, FPA_TEMPERATURE))
    assert (p.channel, p.sequence, p.function_id, p.status) == (0, 1, FPA_TEMPERATURE, 0xFFFFFFFF)
    assert p.data == b""


def test_escape_rule():
    assert boson.escape(bytes([0x8E, 0x9E, 0xAE, 0x00, 0x81])) == bytes.fromhex("9E81 9E91 9EA1 00 81")
    assert boson.unescape(bytes.fromhex("9E81 9E91 9EA1 00 81")) == bytes([0x8E, 0x9E, 0xAE, 0x00, 0x81])
    # markers in the data are escaped and the CRC is of the unescaped bytes
    data = bytes([0x8E, 0xAE, 0x9E, 0x01])
    f = encode_frame(7, 0x00050001, data, status=0)
    assert 0x8E not in f[1:-1] and 0xAE not in f[1:-1]
    body = struct.pack(">BIII", 0, 7, 0x00050001, 0) + data
    assert f == b"\x8E" + boson.escape(body + sdk_crc(body).to_bytes(2, "big")) + b"\xAE"
    assert decode_frame(f).data == data
    # the CRC bytes are escaped too: FFC with sequence 27 has CRC 0x9E3A
    f = encode_frame(27, FFC)
    assert f[-4:] == bytes.fromhex("9E 91 3A AE") and sdk_crc(f[1:14]) == 0x9E3A
    assert decode_frame(f).sequence == 27


def test_damaged_frames_are_named():
    f = bytearray(encode_frame(1, FFC))
    f[5] ^= 0x01
    with pytest.raises(ValueError, match="CRC mismatch: frame says 0x"):
        decode_frame(bytes(f))
    with pytest.raises(ValueError, match="frame too short"):
        decode_frame(b"\x8E\x00\x01\xAE")
    with pytest.raises(ValueError, match="escape byte 0x9E followed by 0x22"):
        decode_frame(b"\x8E\x00\x9E\x22\xAE")
    with pytest.raises(ValueError, match="must start with 0x8E"):
        decode_frame(b"\x00\x01")


def test_frame_reader_resynchronises():
    r = FrameReader()
    a, b = encode_frame(1, FFC), encode_frame(2, FPA_TEMPERATURE)
    cut = a[:6]  # a frame cut short by a reset, then a whole one
    stream = b"boot noise\r\n" + cut + a + b
    got = []
    for i in range(0, len(stream), 5):
        got += r.feed(stream[i:i + 5])
    assert got == [a, b]
    assert r.skipped_bytes == len(b"boot noise\r\n") + len(cut)


@pytest.fixture
def device(tmp_path):
    # the camera's side of the control port; 17.4 C = 0x00AE, an end marker in the data, and line
    # noise with a cut frame before each reply
    d = BosonEmulator(tmp_path / "boson.y16", fpa_c=17.4, preamble=b"\x00debug\x8e\x99")
    yield d
    d.close()


def test_control_round_trip_over_a_pty(device):
    port = boson.open_serial(device.path)
    try:
        c = BosonControl(port)
        assert c.fpa_temperature_c() == pytest.approx(17.4)
        c.ffc()
        assert device.ffcs == 1
        with pytest.raises(BosonError, match=r"function 0x00050002: the camera returned error 0x00000203"):
            c.command(0x00050002)
        assert [p.sequence for p in device.requests] == [1, 2, 3]
        assert all(p.status == 0xFFFFFFFF for p in device.requests)
        device.fpa_decic = -52  # a cold camera: int16
        assert c.fpa_temperature_c() == pytest.approx(-5.2)
        device.mute = True
        with pytest.raises(BosonError, match=r"no reply to function 0x00050030 within 0.2 s"):
            c.fpa_temperature_c(timeout_s=0.2)
    finally:
        port.close()


def test_y16_frame_to_thermal_image():
    k = boson.boson_intrinsics((320, 256), 40.0)
    assert k.fy == pytest.approx(128 / np.tan(np.deg2rad(20))) and (k.cx, k.cy) == (159.5, 127.5)
    counts = np.full((256, 320), 28515, np.uint16)  # 12.0 C in centikelvin
    counts[100:110, 50:60] = 30815  # 35.0 C: a survivor
    cal = BosonCalibrationConfig().calibration()
    img = boson.thermal_from_frame(2.0, counts, k, cal)
    assert img.counts.dtype == np.uint16 and img.temperature_c.dtype == np.float32
    assert img.temperature_c[0, 0] == pytest.approx(12.0, abs=1e-4)
    assert img.temperature_c[105, 55] == pytest.approx(35.0, abs=1e-4)
    # some OpenCV builds hand Y16 over as raw little-endian bytes
    raw = counts.astype("<u2").tobytes()
    img2 = boson.thermal_from_frame(2.0, np.frombuffer(raw, np.uint8).reshape(1, -1), k, cal)
    np.testing.assert_array_equal(img2.counts, counts)
    # a plain Boson's fit: 0.04 C/count with 8000 counts at 10 C
    fit = BosonCalibrationConfig(gain_c_per_count=0.04, offset_c=10.0 - 0.04 * 8000).calibration()
    img3 = boson.thermal_from_frame(2.0, np.full((256, 320), 8625, np.uint16), k, fit)
    assert img3.temperature_c[5, 5] == pytest.approx(35.0, abs=1e-4)
    with pytest.raises(ValueError, match=r"is not Y16 320x256 \(is boson.resolution right"):
        boson.thermal_from_frame(2.0, np.zeros((512, 640), np.uint16), k, cal)
    with pytest.raises(ValueError, match="gain_c_per_count must be positive"):
        ThermalCalibration(gain_c_per_count=0.0)


def today_scene(ids, temps, k, cfg, rng):
    """The simulator's thermal image as it was before counts (the detector's training input)."""
    import cv2

    seen = ids >= 0
    t = np.where(seen, temps[np.where(seen, ids, 0)], cfg.background_c).astype(np.float32)
    t = cv2.GaussianBlur(t, (0, 0), cfg.blur_px) if cfg.blur_px > 0 else t
    v, u = np.mgrid[0:k.height, 0:k.width]
    r2 = (((u - k.cx) ** 2 + (v - k.cy) ** 2) / (k.cx**2 + k.cy**2)).astype(np.float32)
    t -= cfg.vignetting_c * r2
    if cfg.noise and rng is not None:
        t += cfg.netd_c * rng.standard_normal(size=t.shape, dtype=np.float32)
    return t


def test_the_simulator_emits_counts_the_detector_decodes_to_todays_values():
    from minequad.sensors.thermal import ThermalConfig, thermal_image

    k = CameraIntrinsics(320, 256, 351.7, 351.7, 159.5, 127.5)
    rng = np.random.default_rng(3)
    temps = np.array([12.0, 35.0, 45.0, 11.5, -3.0, 0.2, 150.0])  # around 0 C too, where floats are finest
    ids = rng.integers(-1, len(temps), (256, 320))
    for cfg in (ThermalConfig(), ThermalConfig(blur_px=0.0, noise=False),
                ThermalConfig(background_c=0.0, vignetting_c=3.0)):
        img = thermal_image(1.0, ids, temps, k, cfg, np.random.default_rng(7))
        want = today_scene(ids, temps, k, cfg, np.random.default_rng(7))
        assert img.calibration == ThermalCalibration() == BosonCalibrationConfig().calibration()
        assert img.counts.dtype == np.float64 and float(np.median(img.counts)) > 27000  # counts, not C
        assert img.temperature_c.dtype == np.float32
        assert img.temperature_c.tobytes() == want.tobytes()  # bit for bit: no retraining
    grid = np.concatenate([np.linspace(-60, 400, 200001, dtype=np.float32),
                           rng.normal(12, 5, 100000).astype(np.float32)]).reshape(300001, 1)
    cal = ThermalCalibration()
    assert cal.to_celsius(cal.to_counts(grid)).tobytes() == grid.tobytes()


def test_thermal_image_checks_its_counts():
    k = CameraIntrinsics(4, 2, 1.0, 1.0, 1.5, 0.5)
    with pytest.raises(ValueError, match=r"ThermalImage.counts: axis 0 must have size 2"):
        ThermalImage(0.0, "boson", np.zeros((3, 4), np.uint16), k)
    with pytest.raises(ValueError, match=r"ThermalImage.counts: dtype int32 not allowed"):
        ThermalImage(0.0, "boson", np.zeros((2, 4), np.int32), k)
    img = ThermalImage(0.0, "boson", np.full((2, 4), 27315, np.uint16), k)
    np.testing.assert_allclose(img.temperature_c, 0.0, atol=1e-6)
    assert not img.temperature_c.flags.writeable  # shared by every reader


def test_missing_devices_are_named(tmp_path):
    from minequad.backends.hardware import HardwareBackend, HardwareConfig

    with pytest.raises(UserError, match=r"boson: cannot open control port /dev/minequad-test-no-boson: No "):
        boson.BosonDriver(BosonConfig(enabled=True, serial="/dev/minequad-test-no-boson"), float, print)
    with pytest.raises(UserError, match=r"boson: cannot open video device /dev/minequad-test-no-video"):
        boson.BosonDriver(BosonConfig(enabled=True, device="/dev/minequad-test-no-video", serial=None),
                          float, print)
    cfg = HardwareConfig()
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    cfg.boson = BosonConfig(enabled=True, device=str(tmp_path / "none"), serial=None)
    with pytest.raises(UserError, match="boson: cannot open video device"):
        HardwareBackend(cfg)
    cfg.boson.enabled = False
    be = HardwareBackend(cfg)
    try:
        with pytest.raises(UserError, match=r"'thermal' comes from the boson, which is switched off"):
            be.subscribe("robot1", "thermal", print)
    finally:
        be.close()


class Y16Capture:
    """cv2.VideoCapture's part the driver uses, as a V4L2 Boson in Y16 mode answers it."""

    opened: list = []

    def __init__(self, source, api):
        import cv2

        self.source, self.api, self.props = source, api, []
        self.cv2 = cv2
        self.n = 0
        Y16Capture.opened.append(self)

    def isOpened(self):  # noqa: N802 - OpenCV's name
        return True

    def set(self, prop, value):
        self.props.append((prop, value))
        return True

    def read(self):
        time.sleep(1 / 60)
        self.n += 1
        fourcc = dict(self.props).get(self.cv2.CAP_PROP_FOURCC)
        if fourcc != self.cv2.VideoWriter_fourcc(*"Y16 "):
            return True, np.zeros((256, 320, 3), np.uint8)  # what an 8-bit AGC stream would give
        return True, np.full((256, 320), 28515 + self.n, np.uint16)

    def release(self):
        pass


def test_driver_publishes_calibrated_frames(device, monkeypatch):
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", Y16Capture)
    got = []
    cfg = BosonConfig(enabled=True, device="3", serial=device.path, rate_hz=20.0)
    d = boson.BosonDriver(cfg, time.monotonic, lambda s, m: got.append((s, m)))
    try:
        d.start()
        d.wait_ready(5.0)
        deadline = time.monotonic() + 5
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        d.close()
    cap = Y16Capture.opened[-1]
    assert (cap.source, cap.api) == (3, cv2.CAP_V4L2)
    props = [p for p, _ in cap.props]
    assert props.index(cv2.CAP_PROP_FOURCC) < props.index(cv2.CAP_PROP_CONVERT_RGB)  # the order matters
    assert d.fpa_c == pytest.approx(17.4) and device.ffcs == 1
    assert [s for s, _ in got[:3]] == ["thermal"] * 3
    m = got[0][1]
    assert m.frame == "boson" and m.counts.dtype == np.uint16 and 12.0 < float(m.temperature_c[0, 0]) < 12.1
    gaps = np.diff([m.stamp for _, m in got])
    assert gaps.mean() > 0.04  # at most 20 Hz out of a 60 Hz camera (slower only on a loaded machine)
    assert d.counters.frames_grabbed > d.counters.frames_published


# ------------------------------------------------------------------------------ raw Y16 streams
def test_raw_stream_is_recognised_by_what_the_path_is(tmp_path):
    rec, fifo = tmp_path / "rec.y16", tmp_path / "cam"
    rec.write_bytes(b"")
    os.mkfifo(fifo)
    assert boson.raw_y16_kind(str(rec)) == "file" and boson.raw_y16_kind(str(fifo)) == "fifo"
    for v4l2 in ("/dev/null", "3", str(tmp_path / "none"), str(tmp_path)):  # device, index, missing, dir
        assert boson.raw_y16_kind(v4l2) is None
    with pytest.raises(UserError, match=r"boson: raw Y16 recording .*rec.y16 \(boson.device\): 0 bytes is "
                                        r"not a whole number of 320x256 frames of 163840 bytes"):
        boson.BosonDriver(BosonConfig(enabled=True, device=str(rec), serial=None), float, print)
    rec.write_bytes(bytes(2 * 320 * 256 + 2))
    with pytest.raises(UserError, match=r"163842 bytes is not a whole number .*is boson.resolution right"):
        boson.BosonDriver(BosonConfig(enabled=True, device=str(rec), serial=None), float, print)


def collect(d: boson.BosonDriver, got: list, n: int, timeout_s: float = 10.0) -> None:
    d.start()
    d.wait_ready(5.0)
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline and d.error is None:
        time.sleep(0.01)


def test_raw_y16_recording_is_played_at_rate_and_loops(tmp_path):
    frames = [np.full((256, 320), 28515 + 100 * i, np.uint16) for i in range(3)]
    frames[1][10, 20] = 0x8EAE  # every count goes through, little-endian
    rec = tmp_path / "rec.y16"
    rec.write_bytes(b"".join(f.astype("<u2").tobytes() for f in frames))
    got: list = []
    d = boson.BosonDriver(BosonConfig(enabled=True, device=str(rec), serial=None, rate_hz=20.0),
                          time.monotonic, lambda s, m: got.append(m))
    try:
        collect(d, got, 7)
    finally:
        d.close()
    assert d.error is None and len(got) >= 7
    for i, m in enumerate(got[:7]):  # each frame once, in order, then from the start again
        np.testing.assert_array_equal(m.counts, frames[i % 3])
        assert m.counts.dtype == np.uint16 and m.frame == "boson"
    assert got[0].temperature_c[0, 0] == pytest.approx(12.0, abs=1e-4)
    gaps = np.diff([m.stamp for m in got[:7]])
    assert gaps.mean() > 0.045  # 20 Hz at most: the recording's pace, not as fast as it reads (a loaded
    # machine may be slower; how much slower is not this test's business)
    assert d.counters.frames_grabbed - d.counters.frames_published <= 1  # none skipped


def simulated_images(n: int, size=(320, 256)) -> list[ThermalImage]:
    """The simulator's Boson on synthetic scenes: rock, a survivor, a hot engine; each image warmer."""
    from minequad.sensors.thermal import ThermalConfig, thermal_image

    k = boson.boson_intrinsics(size, 40.0)
    rng = np.random.default_rng(5)
    ids = rng.integers(-1, 3, (size[1], size[0]))
    return [thermal_image(0.1 * i, ids, np.array([11.0, 35.0, 95.0]) + i, k, ThermalConfig(), rng)
            for i in range(n)]


class Feeder(threading.Thread):
    """The simulation's thermal stream into the emulator, at ``rate_hz`` of wall time."""

    def __init__(self, emu: BosonEmulator, images: list[ThermalImage], rate_hz: float = 20.0):
        super().__init__(daemon=True)
        self.emu, self.images, self.period = emu, images, 1.0 / rate_hz
        self.halt = threading.Event()

    def run(self) -> None:
        i = 0
        while not self.halt.wait(self.period):
            self.emu.on_thermal(self.images[i % len(self.images)])
            i += 1

    def stop(self) -> None:
        self.halt.set()
        self.join(2.0)


def test_fifo_stream_from_the_emulator_and_its_end(tmp_path):
    images = simulated_images(4)
    wants = [y16_frame(m.counts) for m in images]
    emu = BosonEmulator(tmp_path / "links" / "boson.y16", link=tmp_path / "links" / "boson-serial",
                        size=(320, 256))
    assert (tmp_path / "links" / "boson.y16").is_fifo()
    assert os.readlink(tmp_path / "links" / "boson-serial") == emu.path
    feeder = Feeder(emu, images)
    got: list = []
    cfg = BosonConfig(enabled=True, device=str(emu.fifo), serial=str(emu.link), rate_hz=60.0)
    d = boson.BosonDriver(cfg, time.monotonic, lambda s, m: got.append(m))
    try:
        feeder.start()
        collect(d, got, 6)
        assert d.error is None and len(got) >= 6
        assert d.fpa_c == pytest.approx(17.4) and emu.ffcs == 1
        for m in got:  # each frame whole and in step: exactly one of the simulated images
            assert m.counts.tobytes() in wants
        assert emu.counts["frames_written"] >= 6
    finally:
        feeder.stop()
        emu.close()  # the writer closes: the camera stopped
        deadline = time.monotonic() + 5
        while d.error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        d.close()
    assert str(d.error) == "the camera stopped delivering frames"
    assert not (tmp_path / "links" / "boson.y16").exists()
    assert not (tmp_path / "links" / "boson-serial").exists()
    with pytest.raises(ValueError, match=r"ThermalImage is 640x512, the emulated Boson 320x256 \(thermal"):
        emu.on_thermal(simulated_images(1, (640, 512))[0])


def test_emulator_without_a_reader_drops_frames_and_never_blocks(tmp_path):
    img = simulated_images(1)[0]
    (tmp_path / "boson.y16").write_bytes(b"a recording")
    with pytest.raises(UserError, match=r"boson emulator: .*boson.y16 exists and is not a FIFO"):
        BosonEmulator(tmp_path / "boson.y16")
    os.unlink(tmp_path / "boson.y16")
    os.mkfifo(tmp_path / "boson.y16")  # a stale one from a killed emulator is replaced
    emu = BosonEmulator(tmp_path / "boson.y16")
    try:
        t0 = time.monotonic()
        for _ in range(50):
            emu.on_thermal(img)
        assert time.monotonic() - t0 < 1.0
        time.sleep(0.2)
        assert emu.counts["frames"] == 50 and emu.counts["frames_dropped"] == 48
        assert emu.counts["frames_written"] == 0
    finally:
        t0 = time.monotonic()
        emu.close()
        assert time.monotonic() - t0 < 1.0
    assert not (tmp_path / "boson.y16").exists()


def test_hardware_backend_with_the_emulated_boson(tmp_path):
    from minequad.backends.hardware import HardwareBackend, HardwareConfig

    images = simulated_images(3)
    emu = BosonEmulator(tmp_path / "boson.y16", link=tmp_path / "boson-serial", fpa_c=31.5)
    feeder = Feeder(emu, images)
    feeder.start()
    cfg = HardwareConfig()
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    cfg.boson = BosonConfig(enabled=True, device=str(tmp_path / "boson.y16"),
                            serial=str(tmp_path / "boson-serial"), rate_hz=10.0)
    got: list = []
    try:
        be = HardwareBackend(cfg)  # waits for the FPA temperature, the FFC and a first frame
        try:
            assert be.available_streams() == ["thermal"]
            be.subscribe("robot1", "thermal", got.append)
            be.advance(be.clock.now() + 1.0)
            d = be.drivers["boson"]
            assert d.fpa_c == pytest.approx(31.5) and emu.ffcs == 1
            assert [p.function_id for p in emu.requests] == [FPA_TEMPERATURE, FFC]
        finally:
            be.close()
    finally:
        feeder.stop()
        emu.close()
    assert 6 <= len(got) <= 12  # 10 Hz for a second
    for m in got:
        assert isinstance(m, ThermalImage) and m.counts.dtype == np.uint16
        err = min(float(np.abs(m.temperature_c - img.temperature_c).max()) for img in images)
        assert err <= 0.005 + 1e-4  # half a count: the uint16 rounding
    assert len({float(m.temperature_c[0, 0]) for m in got}) > 1  # the simulated images, in turn
