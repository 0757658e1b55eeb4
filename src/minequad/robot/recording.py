"""Rerun logging of a World: the ground once, then every robot's bodies and feet over time."""

from __future__ import annotations

import mujoco
import numpy as np
import rerun as rr

from minequad.robot.world import World

LEG_COLORS = ((230, 80, 60), (230, 160, 60), (60, 140, 230), (60, 200, 200))  # FL, RL, FR, RR (leg order)


def log_ground(rec: rr.RecordingStream, world: World, stride: int = 4) -> None:
    """Height fields as meshes, boxes and planes as boxes (static, at time 0)."""
    m = world.ground.model
    d = world.ground.data
    for g in range(m.ngeom):
        if m.geom_group[g] == 5:  # visual-only geometry of a mine: too heavy to log per run
            continue
        pos, mat = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        t = m.geom_type[g]
        name = f"world/ground/{g}"
        if t == mujoco.mjtGeom.mjGEOM_HFIELD:
            h = m.geom_dataid[g]
            nrow, ncol = int(m.hfield_nrow[h]), int(m.hfield_ncol[h])
            sx, sy, sz, _ = m.hfield_size[h]
            adr = m.hfield_adr[h]
            z = m.hfield_data[adr:adr + nrow * ncol].reshape(nrow, ncol)[::stride, ::stride]
            ys = np.linspace(-sy, sy, nrow)[::stride]
            xs = np.linspace(-sx, sx, ncol)[::stride]
            X, Y = np.meshgrid(xs, ys)
            verts = np.stack([X, Y, z * sz], -1).reshape(-1, 3) @ mat.T + pos
            r, c = z.shape
            idx = np.arange(r * c).reshape(r, c)
            a, b, cc, dd = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
            tris = np.concatenate([np.stack([a, b, dd], -1).reshape(-1, 3),
                                   np.stack([a, dd, cc], -1).reshape(-1, 3)])
            rec.log(name, rr.Mesh3D(vertex_positions=verts.astype(np.float32), triangle_indices=tris,
                                    albedo_factor=[120, 110, 95]), static=True)
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            rec.log(name, rr.Boxes3D(centers=[pos], half_sizes=[m.geom_size[g]],
                                     quaternions=[_xyzw(mat)], colors=[(120, 90, 60)]), static=True)
        elif t == mujoco.mjtGeom.mjGEOM_PLANE:
            sx, sy = m.geom_size[g][:2]
            sx, sy = min(sx, 40.0), min(sy, 40.0)
            rec.log(name, rr.Boxes3D(centers=[pos - 0.005 * mat[:, 2]], half_sizes=[(sx, sy, 0.005)],
                                     quaternions=[_xyzw(mat)], colors=[(110, 100, 90)], fill_mode="solid"),
                    static=True)


def _xyzw(mat: np.ndarray) -> rr.Quaternion:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(mat).ravel())
    return rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]])


def _trunk_half(m: mujoco.MjModel, robot) -> np.ndarray:
    """Half sizes of the trunk's first box (the trunk itself; the payload box comes after it)."""
    box = mujoco.mjtGeom.mjGEOM_BOX
    g = next(g for g in robot.geom_ids if m.geom_bodyid[g] == robot.trunk_body and m.geom_type[g] == box)
    return m.geom_size[g]


def log_robots(rec: rr.RecordingStream, world: World) -> None:
    """One time point: trunk box, leg segments, toes and body frames of every robot."""
    rec.set_time("sim_time", duration=world.time)
    d, m = world.data, world.model
    for name, robot in world.robots.items():
        pose = robot.body_pose()
        w, x, y, z = pose.quaternion
        rec.log(f"world/{name}/trunk", rr.Transform3D(translation=pose.position,
                                                      quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
        half = _trunk_half(m, robot)
        rec.log(f"world/{name}/trunk/box", rr.Boxes3D(half_sizes=[half], colors=[(90, 95, 110)],
                                                      fill_mode="solid"))
        spec = robot.robot_model
        strips, bodies = [], []
        for leg, foot in zip(spec.leg_names, spec.feet, strict=True):
            pts = [d.xpos[m.body(f"{name}/{leg}_{part}").id] for part in spec.leg_bodies]
            pts.append(d.site_xpos[robot.site_ids[foot]])
            strips.append(np.array(pts))
            bodies.extend(pts[:3])
        rec.log(f"world/{name}/legs", rr.LineStrips3D(strips, radii=0.02, colors=list(LEG_COLORS)))
        rec.log(f"world/{name}/joints", rr.Points3D(np.array(bodies), radii=0.03, colors=(40, 40, 40)))
        feet = np.array([d.site_xpos[robot.site_ids[f]] for f in spec.feet])
        rec.log(f"world/{name}/feet", rr.Points3D(feet, radii=spec.legs.toe_radius, colors=list(LEG_COLORS)))
        rec.log(f"world/{name}/fallen", rr.Scalars(float(robot.fallen)))
        st = robot.state().twist
        rec.log(f"world/{name}/twist/vx", rr.Scalars(st.vx))
        rec.log(f"world/{name}/twist/vy", rr.Scalars(st.vy))
        rec.log(f"world/{name}/twist/wz", rr.Scalars(st.wz))
