"""Rendered sensors in hand-made MuJoCo scenes: stereo depth, thermal, segmentation."""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco's first import picks an OpenGL platform

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from minequad.messages import ARTIFACT_CLASSES  # noqa: E402
from minequad.sensors.camera import CameraRig, camera_intrinsics  # noqa: E402
from minequad.sensors.materials import default_materials, geom_temperatures  # noqa: E402
from minequad.sensors.segmentation import geom_labels, segmentation_image  # noqa: E402
from minequad.sensors.stereo import StereoConfig, stereo_frame  # noqa: E402
from minequad.sensors.thermal import ThermalConfig, thermal_image  # noqa: E402

BASELINE = 0.063


def scene(wall_x: float) -> str:
    """A textured rock wall ``wall_x`` m ahead of a ZED-like pair with a headlight, a survivor
    (artifact 0) and a phone (artifact 1) in front of the wall, no other light."""
    b = BASELINE / 2
    return f"""
<mujoco>
  <visual><headlight active="0" ambient="0 0 0" diffuse="0 0 0"/></visual>
  <asset>
    <texture name="rock" type="2d" builtin="flat" mark="random" random="0.5" rgb1=".45 .42 .38"
             rgb2=".9 .85 .8" width="1024" height="1024"/>
    <material name="rock" texture="rock" texrepeat="2 2"/>
  </asset>
  <worldbody>
    <geom name="wall" type="plane" pos="{wall_x} 0 0" zaxis="-1 0 0" size="4 3 0.1" material="rock"/>
    <body name="artifact_0" pos="{wall_x - 0.6} -0.5 -0.2">
      <geom type="box" size="0.2 0.2 0.4" rgba=".7 .5 .4 1"/>
    </body>
    <body name="artifact_1" pos="{wall_x - 0.6} 0.6 -0.3">
      <geom type="box" size="0.04 0.08 0.01" rgba=".1 .1 .1 1"/>
    </body>
    <body name="head">
      <camera name="zed_left" pos="0 {b} 0" xyaxes="0 -1 0 0 0 1" fovy="54"/>
      <camera name="zed_right" pos="0 {-b} 0" xyaxes="0 -1 0 0 0 1" fovy="54"/>
      <camera name="boson" pos="0 0 -0.05" xyaxes="0 -1 0 0 0 1" fovy="40"/>
      <light name="headlight" pos="0 0 0.02" dir="1 0 0" mode="fixed" cutoff="60" exponent="1"
             diffuse="1 1 0.95" attenuation="1 0 0.05" castshadow="false"/>
    </body>
  </worldbody>
</mujoco>"""


@pytest.fixture(scope="module")
def rig_at_2m():
    m = mujoco.MjModel.from_xml_string(scene(2.0))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rig = CameraRig(m, d)
    yield m, d, rig
    rig.close()


def test_stereo_depth_on_textured_wall_within_stereo_error(rig_at_2m):
    m, _, rig = rig_at_2m
    cfg = StereoConfig()
    w, h = cfg.size
    k = camera_intrinsics(m, "zed_left", w, h)
    frame = stereo_frame(0.2, rig.rgb("zed_left", w, h), rig.rgb("zed_right", w, h), k, BASELINE, cfg,
                         np.random.default_rng(0))
    assert frame.left.shape == (376, 672, 3) and frame.left.mean() > 20  # the headlight lights the wall
    # The wall, away from the boxes: z = 2 m on every pixel.
    # (SGBM finds no match in the leftmost numDisparities columns, as any block matcher.)
    wall = frame.depth[40:120, 100:300]
    valid = wall > 0
    assert valid.mean() > 0.9
    # Expected stereo error dz = z^2 dd / (f b) for SGBM's sub-pixel disparity error dd ~ 0.5 px
    # (its sub-pixel estimate locks towards whole pixels).
    dz = 2.0**2 * 0.5 / (k.fx * BASELINE)
    err = wall[valid] - 2.0
    assert abs(np.median(err)) < dz
    assert np.percentile(np.abs(err), 90) < 1.5 * dz


def test_stereo_depth_at_a_smaller_size(rig_at_2m):
    """Matched on the area-downscaled pair: depth at that size, in metres with the scaled intrinsics."""
    m, _, rig = rig_at_2m
    cfg = StereoConfig(depth_size=(336, 192))
    w, h = cfg.size
    k = camera_intrinsics(m, "zed_left", w, h)
    frame = stereo_frame(0.2, rig.rgb("zed_left", w, h), rig.rgb("zed_right", w, h), k, BASELINE, cfg,
                         np.random.default_rng(0))
    assert frame.left.shape == (376, 672, 3) and frame.depth.shape == (192, 336)
    kd = k.scaled(336, 192)
    wall = frame.depth[20:60, 50:150]
    valid = wall > 0
    assert valid.mean() > 0.9
    dz = 2.0**2 * 0.5 / (kd.fx * BASELINE)  # twice the full-size error: half the disparity
    assert abs(np.median(wall[valid] - 2.0)) < dz
    off = stereo_frame(0.2, frame.left, frame.right, k, BASELINE, cfg.model_copy(update={"depth": False}),
                       None).depth
    assert off.shape == (192, 336) and not off.any()
    with pytest.raises(ValueError, match="at most the resolution"):
        StereoConfig(depth_size=(1280, 720))
    with pytest.raises(ValueError, match="not within the image"):
        dataclasses.replace(frame, depth=np.zeros((400, 336), np.float32))


def test_stereo_fails_in_the_dark():
    xml = scene(2.0).replace('diffuse="1 1 0.95"', 'diffuse="0 0 0"')
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rig = CameraRig(m, d)
    cfg = StereoConfig()
    w, h = cfg.size
    k = camera_intrinsics(m, "zed_left", w, h)
    frame = stereo_frame(0.0, rig.rgb("zed_left", w, h), rig.rgb("zed_right", w, h), k, BASELINE, cfg,
                         np.random.default_rng(0))
    rig.close()
    assert frame.left.mean() < 3
    assert (frame.depth > 0).mean() < 0.02


def test_survivor_hot_in_thermal_and_segmented(rig_at_2m):
    m, _, rig = rig_at_2m
    artifacts = [{"type": "survivor", "position": [1.4, -0.5, -0.2]},
                 {"type": "cell_phone", "position": [1.4, 0.6, -0.3]}]
    cls, inst = geom_labels(m, artifacts)
    table = default_materials()
    temps = geom_temperatures(m, table, inst, [a["type"] for a in artifacts], [])
    cfg = ThermalConfig()
    w, h = cfg.size
    k = camera_intrinsics(m, "boson", w, h)
    ids = rig.segmentation("boson", w, h)
    img = thermal_image(0.0, ids, temps, k, cfg, np.random.default_rng(1))
    t = img.temperature_c
    survivor = inst[np.maximum(ids, 0)] == 0
    assert survivor.mean() > 0.02
    inner = survivor & np.roll(survivor, 3, 0) & np.roll(survivor, -3, 0) & np.roll(survivor, 3, 1) \
        & np.roll(survivor, -3, 1)
    assert np.median(t[inner]) == pytest.approx(table["survivor"].temperature_c, abs=1.0)
    rock = (ids == m.geom("wall").id)
    assert np.median(t[rock]) == pytest.approx(table["rock"].temperature_c, abs=1.0)
    # Noise: pixel-to-pixel differences on the flat rock match the NETD (after the optics' blur).
    assert np.std(t[rock]) < 0.8
    # Segmentation of the left camera: survivor and phone carry their class and instance.
    wz, hz = StereoConfig().size
    seg = segmentation_image(0.0, rig.segmentation("zed_left", wz, hz), cls, inst, "zed_left")
    for i, name in enumerate(["survivor", "cell_phone"]):
        mask = seg.instance_id == i
        assert mask.any(), name
        assert (seg.class_id[mask] == ARTIFACT_CLASSES.index(name)).all()
    assert (seg.class_id[seg.instance_id < 0] == 0).all()


def test_segmentation_decode_matches_mujoco_and_depth_is_metric(rig_at_2m):
    m, _, rig = rig_at_2m
    w, h = StereoConfig().size
    ours = rig.segmentation("zed_left", w, h)
    r = rig._renderer(w, h)  # MuJoCo's own decoder on the same (single-sample) context
    r.enable_segmentation_rendering()
    r.update_scene(rig.data, camera="zed_left", scene_option=rig.option)
    seg = r.render()
    r.disable_segmentation_rendering()
    theirs = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    assert (ours == theirs).all()
    # Without multisampling every id is a real geom (no blended edge colours).
    assert set(np.unique(ours)) <= {-1, *range(m.ngeom)}
    depth = rig.depth("zed_left", w, h)
    assert np.median(depth[ours == m.geom("wall").id]) == pytest.approx(2.0, abs=0.01)
