"""Small arenas built from boxes, shared by the stack tests and the scenarios."""

from __future__ import annotations

from dm_control import mjcf

from minequad.robot.arena import ARENA_XML, Arena


def drift() -> Arena:
    """A straight 20 m drift, 4.4 m wide, closed behind the start."""
    root = mjcf.from_path(str(ARENA_XML))
    root.model = "drift"
    wb = root.worldbody
    wb.add("geom", name="ground", type="plane", size=[40, 40, 0.1], dclass="terrain")
    for name, pos, size in (
        ("left", (8.0, 2.2, 1.5), (11.0, 0.2, 1.6)),
        ("right", (8.0, -2.2, 1.5), (11.0, 0.2, 1.6)),
        ("back", (-3.2, 0.0, 1.5), (0.2, 2.4, 1.6)),
    ):
        wb.add("geom", name=name, type="box", size=list(size), pos=list(pos), dclass="terrain")
    wb.add("geom", name="roof", type="box", size=[11.0, 2.4, 0.1], pos=[8.0, 0, 3.1], dclass="terrain")
    return Arena(name="drift", mjcf_root=root, start_xy_yaw=(0.0, 0.0, 0.0))
