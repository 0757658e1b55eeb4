"""ZED Mini over UVC: calibration file, rectification, depth from a side-by-side video, known disparity."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from minequad.backends.hardware import zed
from minequad.errors import UserError
from minequad.sensors.stereo import StereoConfig

W, H = 672, 376
FX, CX, CY = 366.0, 336.0, 188.0
BASELINE_MM = 63.0
DISPARITY = 16  # px: depth = FX * 0.063 / 16 = 1.441 m


def conf_text(cy_right: float = CY, k1: float = 0.0, extra: str = "") -> str:
    cam = "fx={fx}\nfy={fx}\ncx={cx}\ncy={cy}\nk1={k1}\nk2=0.0\n"
    hd = "fx=700\nfy=700\ncx=640\ncy=360\nk1=-0.17\nk2=0.027\n"
    return (f"[LEFT_CAM_HD]\n{hd}\n[RIGHT_CAM_HD]\n{hd}\n"
            f"[LEFT_CAM_VGA]\n{cam.format(fx=FX, cx=CX, cy=CY, k1=k1)}\n"
            f"[RIGHT_CAM_VGA]\n{cam.format(fx=FX, cx=CX, cy=cy_right, k1=k1)}\n"
            f"[STEREO]\nBaseline={BASELINE_MM}\nTY=0.0\nTZ=0.0\nCV_VGA=0.0\nRX_VGA=0.0\nRZ_VGA=0.0\n"
            f"CV_HD=0.0012\nRX_HD=0.003\nRZ_HD=-0.0008\n{extra}\n[MISC]\nSensor_ID=1\n")


def texture(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    g = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.2)
    g = (g - g.min()) / (g.max() - g.min())
    return cv2.cvtColor((g * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def side_by_side(rng: np.random.Generator, dy_right: int = 0) -> np.ndarray:
    """A fronto-parallel textured plane: every pixel at disparity DISPARITY, right view shifted by dy."""
    big = texture(rng, W + DISPARITY, H + 2 * abs(dy_right) + 2)
    o = abs(dy_right) + 1
    left = big[o:o + H, 0:W]
    right = big[o - dy_right:o - dy_right + H, DISPARITY:DISPARITY + W]  # x_r = x_l - d, y_r = y_l + dy
    return np.concatenate([left, right], axis=1)


def expected_depth() -> float:
    return FX * BASELINE_MM * 1e-3 / DISPARITY


def test_parse_calibration():
    cal = zed.parse_zed_calibration(conf_text(), "672x376", "SN123.conf")
    assert cal.size == (672, 376)
    assert cal.left.k[0, 0] == FX and cal.right.k[1, 2] == CY
    np.testing.assert_allclose(cal.translation_m, [-0.063, 0, 0])
    np.testing.assert_allclose(cal.rotation, np.eye(3))
    hd = zed.parse_zed_calibration(conf_text(), "1280x720", "SN123.conf")
    assert hd.left.dist[0] == pytest.approx(-0.17)
    r_expected, _ = cv2.Rodrigues(np.array([0.003, 0.0012, -0.0008]))  # (RX, CV, RZ)
    np.testing.assert_allclose(hd.rotation, r_expected)


@pytest.mark.parametrize("text, match", [
    (conf_text().replace("[RIGHT_CAM_VGA]", "[RIGHT_CAM_XGA]"), r"\[RIGHT_CAM_VGA\]: missing section"),
    (conf_text().replace("Baseline=63.0", "Baseline=abc"),
     r"SN1.conf:\d+: \[STEREO\] Baseline: 'abc' is not"),
    (conf_text().replace("Baseline=63.0", "Baseline=-63"), r"Baseline: must be positive"),
    (conf_text().replace(f"fx={FX}\nfy={FX}\ncx={CX}", f"fy={FX}\ncx={CX}", 1),
     r"SN1.conf:\d+: \[LEFT_CAM_VGA\] fx: missing"),
    ("no sections here\n", "not a Stereolabs calibration file"),
])
def test_calibration_errors(text, match):
    with pytest.raises(UserError, match=match):
        zed.parse_zed_calibration(text, "672x376", "SN1.conf")


def test_unknown_resolution_and_missing_file(tmp_path):
    with pytest.raises(UserError, match="not a ZED Mini mode"):
        zed.parse_zed_calibration(conf_text(), "640x480")
    with pytest.raises(UserError, match="cannot read ZED calibration"):
        zed.load_zed_calibration(tmp_path / "SN0.conf", "672x376")


def valid_depth(frame) -> np.ndarray:
    d = frame.depth[20:-20, 100:-20]
    return d[d > 0]


def test_rectified_depth_of_a_known_disparity():
    rng = np.random.default_rng(0)
    cfg = StereoConfig()
    # the right camera's principal point is 6 px lower: rows only match after rectification
    cal = zed.parse_zed_calibration(conf_text(cy_right=CY + 6), "672x376")
    frame = side_by_side(rng, dy_right=6)
    rect = zed.rectification(cal)
    assert rect.baseline_m == pytest.approx(0.063, rel=1e-9)
    out = zed.stereo_from_frame(3.0, frame, rect, cfg)
    d = valid_depth(out)
    assert d.size > 0.8 * (H - 40) * (W - 120)
    assert np.median(d) == pytest.approx(expected_depth() * rect.intrinsics.fx / FX, rel=0.01)
    # the same pair taken as already rectified (ignoring the calibration) is mismatched by 6 rows
    naive = zed.rectification(zed.parse_zed_calibration(conf_text(), "672x376"))
    bad = valid_depth(zed.stereo_from_frame(3.0, frame, naive, cfg))
    good_fraction = np.mean(np.abs(bad - expected_depth()) < 0.02 * expected_depth()) if bad.size else 0.0
    assert good_fraction < 0.5


def test_driver_on_a_side_by_side_video(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "zedm.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (2 * W, H))
    assert writer.isOpened()
    for _ in range(4):
        writer.write(side_by_side(rng))
    writer.release()
    cal = zed.parse_zed_calibration(conf_text(), "672x376")
    got = []
    done = threading.Event()

    def emit(stream, msg):
        got.append((stream, msg))
        done.set()

    drv = zed.ZedDriver(str(path), cal, StereoConfig(rate_hz=100.0), lambda: 7.0, emit)
    drv.start()
    try:
        drv.wait_ready(5.0)
        assert done.wait(10.0)
    finally:
        drv.close()
    stream, f = got[0]
    assert stream == "stereo" and f.frame == "zed_left" and f.stamp == 7.0
    assert f.left.shape == (H, W, 3) and f.baseline_m == pytest.approx(0.063)
    assert np.median(valid_depth(f)) == pytest.approx(expected_depth(), rel=0.01)


def test_driver_rejects_wrong_frame_size(tmp_path):
    path = tmp_path / "mono.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (W, H))
    writer.write(texture(np.random.default_rng(2), W, H))
    writer.release()
    cal = zed.parse_zed_calibration(conf_text(), "672x376")
    drv = zed.ZedDriver(str(path), cal, StereoConfig(), lambda: 0.0, lambda s, m: None)
    drv.start()
    try:
        with pytest.raises(UserError, match=r"frames are 672x376, expected side-by-side 1344x376"):
            drv.wait_ready(5.0)
    finally:
        drv.close()


def test_missing_camera():
    cal = zed.parse_zed_calibration(conf_text(), "672x376")
    with pytest.raises(UserError, match="zed: cannot open video source /dev/video-none"):
        zed.ZedDriver("/dev/video-none", cal, StereoConfig(), lambda: 0.0, lambda s, m: None)
