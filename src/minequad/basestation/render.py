"""Rerun output of the operator view (paper Fig. 4): the reconstructed cloud per robot, the topological
graphs with the detections, trajectories, and a status monitor per robot.

Two spaces show the same map: ``world`` (3-D) and ``topdown`` (x right, y up: the operator's plan
view), plus ``status/<robot>`` documents and a ``detections`` log. The mine's drifts and ground-truth
artifacts are drawn in grey when the mine is known (simulation). Each robot's global frontiers (open in
its colour, closed ones greyer), its claim (an arrow from its pose estimate) and its walked trail are
drawn in both spaces.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from minequad.basestation.view import Basestation, RobotView, Snapshot
from minequad.geometry import polyline_length

COLOURS = [(240, 120, 30), (40, 150, 240), (90, 200, 70), (210, 80, 210), (240, 210, 40), (40, 210, 200)]
GREY = (140, 140, 140)
MAP_Z = 0.0  # height of the 2-D map-frame rows (frontiers, trail) in the 3-D view: they carry none


def colour(i: int) -> tuple[int, int, int]:
    return COLOURS[i % len(COLOURS)]


def mix(c: tuple[int, int, int], other: tuple[int, int, int], w: float) -> tuple[int, int, int]:
    """``c`` moved a fraction ``w`` towards ``other``."""
    return tuple(int(round((1 - w) * a + w * b)) for a, b in zip(c, other, strict=True))


def _xyz(xy: np.ndarray) -> np.ndarray:
    """Map-frame xy -> 3-D points at :data:`MAP_Z`."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), MAP_Z)])


def _td(p: np.ndarray) -> np.ndarray:
    """World xy -> top-down image coordinates (Rerun's 2-D y points down: flip it)."""
    p = np.asarray(p, float).reshape(-1, 3)
    return np.column_stack([p[:, 0], -p[:, 1]])


def status_text(name: str, v) -> str:
    lines = [f"## {name}"]
    if v.mission is not None:
        m = v.mission
        lines += [
            f"- state: **{m.label}**",
            f"- elapsed: {m.elapsed_s:.0f} s of {m.time_limit_s:.0f} s",
            f"- turns taken: {''.join(m.turns_taken) or '-'}; queued: {''.join(m.turns_left) or '-'}",
            f"- keyframes (robot): {m.keyframes}",
        ]
    if v.status is not None:
        s = v.status
        x, y, z = s.pose.position
        lines += [
            f"- pose: ({x:.1f}, {y:.1f}, {z:.1f}) at t={s.stamp:.0f} s",
            f"- mode: {s.mode.value}",
            f"- fallen: {'YES' if s.fallen else 'no'}",
        ]
    lines += [
        f"- at basestation: {len(v.keyframes)} keyframes, {len(v.artifacts)} artifacts, "
        f"{len(v.bluetooth)} phones, {v.rows} rows / {v.bytes / 1e3:.0f} kB"
    ]
    if v.frontiers is not None or len(v.trail):
        f = v.frontiers
        n = 0 if f is None else len(f.open_xy())
        claim = f"f{f.claim}" if f is not None and f.claim >= 0 else "-"
        lines += [f"- frontiers: {n} open, claim {claim}; trail {polyline_length(v.trail):.0f} m"]
    return "\n".join(lines)


class Recorder:
    def __init__(self, rrd: Path, app_id: str = "minequad_basestation") -> None:
        import rerun as rr
        import rerun.blueprint as rrb

        from minequad.viz import open_recording

        self.rr = rr
        self.rec = open_recording(app_id, rrd)
        self.rec.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="topdown", name="map (top-down)"),
                    rrb.Spatial3DView(origin="world", name="map (3-D)"),
                    rrb.Vertical(
                        rrb.TextDocumentView(origin="status", name="robots"),
                        rrb.TextLogView(origin="detections", name="detections"),
                    ),
                    rrb.Vertical(
                        rrb.TextDocumentView(origin="reports/list", name="reports"),
                        rrb.Spatial2DView(origin="reports/thumbnail", name="latest report's view"),
                        rrb.TextLogView(origin="reports/log", name="report log"),
                    ),
                    column_shares=[3, 3, 2, 2],
                )
            )
        )
        self.order: dict[str, int] = {}
        self._logged: set[tuple[bytes, bool]] = set()
        self._posted = 0  # submissions already logged

    def close(self) -> None:
        self.rec.flush(timeout_sec=30.0)

    def mine(self, meta: dict, graph) -> None:
        rr, rec = self.rr, self.rec
        grey = (110, 110, 110)
        for u, v, e in graph.edges(data=True):
            poly = np.asarray(e["polyline"], float)
            rec.log(
                f"world/mine/drifts/{u}_{v}", rr.LineStrips3D([poly], colors=[grey], radii=0.05), static=True
            )
            rec.log(
                f"topdown/mine/drifts/{u}_{v}",
                rr.LineStrips2D([_td(poly)], colors=[grey], radii=0.15),
                static=True,
            )
        arts = meta.get("artifacts", [])
        if arts:
            pos = np.array([a["position"] for a in arts], float)
            labels = [a["type"] for a in arts]
            rec.log(
                "world/mine/artifacts",
                rr.Points3D(pos, radii=0.3, colors=[(160, 160, 160)], labels=labels),
                static=True,
            )
            rec.log(
                "topdown/mine/artifacts",
                rr.Points2D(_td(pos), radii=0.8, colors=[(160, 160, 160)], labels=labels),
                static=True,
            )

    def snapshot(self, snap: Snapshot, base: Basestation, clouds: bool = True, reports=None) -> None:
        """``reports``: the report manager (its submissions and their command-post results)."""
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=float(snap.stamp))
        for name, v in snap.robots.items():
            c = colour(self.order.setdefault(name, len(self.order)))
            if clouds and v.keyframes:
                pts = base.cloud(v)
                rec.log(f"world/robots/{name}/cloud", rr.Points3D(pts, radii=0.04, colors=[c]))
                rec.log(f"topdown/robots/{name}/cloud", rr.Points2D(_td(pts), radii=0.06, colors=[c]))
            g = v.topology
            if g.number_of_nodes():
                p = np.array([g.nodes[i]["position"] for i in g.nodes])
                segs = [np.array([g.nodes[a]["position"], g.nodes[b]["position"]]) for a, b in g.edges]
                rec.log(f"world/robots/{name}/graph/vertices", rr.Points3D(p, radii=0.25, colors=[c]))
                rec.log(f"topdown/robots/{name}/graph/vertices", rr.Points2D(_td(p), radii=0.4, colors=[c]))
                if segs:
                    rec.log(f"world/robots/{name}/graph/edges", rr.LineStrips3D(segs, colors=[c], radii=0.06))
                    rec.log(
                        f"topdown/robots/{name}/graph/edges",
                        rr.LineStrips2D([_td(s) for s in segs], colors=[c], radii=0.12),
                    )
            if len(v.trajectory) > 1:
                rec.log(
                    f"world/robots/{name}/trajectory", rr.LineStrips3D([v.trajectory], colors=[c], radii=0.05)
                )
                rec.log(
                    f"topdown/robots/{name}/trajectory",
                    rr.LineStrips2D([_td(v.trajectory)], colors=[c], radii=0.1),
                )
            if v.status is not None:
                p = np.asarray(v.status.pose.position, float)[None]
                label = [f"{name}: {v.mission.label if v.mission else v.status.mode.value}"]
                rec.log(f"world/robots/{name}/now", rr.Points3D(p, radii=0.5, colors=[c], labels=label))
                rec.log(
                    f"topdown/robots/{name}/now", rr.Points2D(_td(p), radii=1.2, colors=[c], labels=label)
                )
            placed = [a for a in v.artifacts if a.position is not None]
            if placed:
                pos = np.array([a.position for a in placed])
                labels = [
                    f"{a.report.type} {a.report.confidence:.2f}"
                    + (" +1" if a.match and a.match.artifact is not None else "")
                    for a in placed
                ]
                rec.log(
                    f"world/robots/{name}/detections", rr.Points3D(pos, radii=0.4, colors=[c], labels=labels)
                )
                rec.log(
                    f"topdown/robots/{name}/detections",
                    rr.Points2D(_td(pos), radii=1.0, colors=[c], labels=labels),
                )
            for a in placed:
                if (a.hash, a.acked) not in self._logged:
                    self._logged.add((a.hash, a.acked))
                    x, y, z = a.position
                    rec.log(
                        "detections",
                        rr.TextLog(
                            f"{name} {a.report.id}: {a.report.type} at ({x:.1f}, {y:.1f}, {z:.1f}) conf "
                            f"{a.report.confidence:.2f}{' [acked]' if a.acked else ''}"
                            + (
                                ""
                                if a.match is None
                                else (
                                    " SCORED"
                                    if a.match.artifact is not None
                                    else f" (nearest {a.match.distance_m:.1f} m)"
                                )
                            )
                        ),
                    )
            if v.bluetooth:
                pos = np.array([b.pose.position for b, _ in v.bluetooth], float)
                labels = [f"phone {b.mac} {b.rssi_dbm:.0f} dBm" for b, _ in v.bluetooth]
                rec.log(
                    f"topdown/robots/{name}/bluetooth",
                    rr.Points2D(_td(pos), radii=0.8, colors=[c], labels=labels),
                )
            self.frontiers(name, v, c)
            self.trail(name, v, c)
            rec.log(f"status/{name}", rr.TextDocument(status_text(name, v), media_type=rr.MediaType.MARKDOWN))
        s = snap.summary()
        if reports is not None:
            self.submissions(reports)
        rec.log(
            "status/clusters",
            rr.TextDocument(
                f"{s['reports']} clusters at the basestation, {s['acked']} acked"
                + (f"; {s['clusters_scoring']} of {s['artifacts_in_mine']} artifacts within 5 m of one"
                   if s["artifacts_in_mine"] else ""),
                media_type=rr.MediaType.MARKDOWN,
            ),
        )

    def frontiers(self, name: str, v: RobotView, c: tuple[int, int, int]) -> None:
        """Open frontiers in the robot's colour, closed ones greyer and smaller (labelled with their
        status), the claim as an arrow from the robot's pose estimate. Logged, empty too, whenever a set
        is known: a frontier that closes or a claim that is released must not linger on screen."""
        fs = v.frontiers
        if fs is None:
            return
        rr, rec = self.rr, self.rec
        is_open = np.array([s == "open" for s in fs.status], bool)
        parts = (("open", is_open, 0.6, c), ("closed", ~is_open, 0.35, mix(c, GREY, 0.7)))
        for part, m, radius, col in parts:
            pts = _xyz(fs.xy[m])
            labels = [f"f{i}" if part == "open" else f"f{i} {s}"
                      for i, s, k in zip(fs.ids, fs.status, m, strict=True) if k]
            rec.log(f"world/robots/{name}/frontiers/{part}",
                    rr.Points3D(pts, radii=radius, colors=[col], labels=labels))
            rec.log(f"topdown/robots/{name}/frontiers/{part}",
                    rr.Points2D(_td(pts), radii=2 * radius, colors=[col], labels=labels))
        self._claim(name, v, c)

    def _claim(self, name: str, v: RobotView, c: tuple[int, int, int]) -> None:
        rr, rec = self.rr, self.rec
        to = v.frontiers.claim_xy()
        # from the pose estimate it reports; a robot whose status has not arrived: from its trail's end
        here = (np.asarray(v.status.pose.position, float) if v.status is not None
                else _xyz(v.trail[-1])[0] if len(v.trail) else None)
        paths = (f"world/robots/{name}/frontiers/claim", f"topdown/robots/{name}/frontiers/claim")
        if to is None or here is None:
            for path in paths:
                rec.log(path, rr.Clear(recursive=False))
            return
        to = _xyz(to)[0]
        label = [f"claim f{v.frontiers.claim}"]
        rec.log(paths[0], rr.Arrows3D(origins=[here], vectors=[to - here], colors=[c], radii=0.08,
                                      labels=label))
        rec.log(paths[1], rr.Arrows2D(origins=_td(here), vectors=_td(to) - _td(here), colors=[c],
                                      radii=0.2, labels=label))

    def trail(self, name: str, v: RobotView, c: tuple[int, int, int]) -> None:
        """The drifts the robot has walked: a wide, paler strip under its trajectory."""
        if len(v.trail) < 2:
            return
        rr, rec = self.rr, self.rec
        pts, col = _xyz(v.trail), mix(c, (255, 255, 255), 0.4)
        rec.log(f"world/robots/{name}/trail", rr.LineStrips3D([pts], colors=[col], radii=0.1))
        rec.log(f"topdown/robots/{name}/trail", rr.LineStrips2D([_td(pts)], colors=[col], radii=0.3,
                                                                draw_order=10.0))

    def submissions(self, reports) -> None:
        """The reports to the command post: a table with their results, each one's thumbnail."""
        rr, rec = self.rr, self.rec
        subs = reports.submissions
        lines = [f"## command post: score {reports.score}, {reports.budget - reports.left} "
                 f"of {reports.budget} reports", "", "| # | t (s) | type | confidence | result |",
                 "|---|---|---|---|---|"]
        for i, sub in enumerate(subs, 1):
            res = ("**scored**" if sub.scored else (sub.status or "no point") if sub.scored is not None
                   else sub.status)
            lines.append(f"| {i} | {sub.stamp:.0f} | {sub.type} | {sub.confidence:.2f} | {res} |")
        rec.log("reports/list", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN))
        for i, sub in enumerate(subs[self._posted:], self._posted + 1):
            x, y, z = sub.position
            rec.log("reports/log",
                    rr.TextLog(f"report {i}: {sub.type} at ({x:.1f}, {y:.1f}, {z:.1f}) conf "
                               f"{sub.confidence:.2f}: {'SCORED' if sub.scored else sub.status}"))
            if sub.thumbnail:  # one entity: the timeline shows each report's view when it was made
                rec.log("reports/thumbnail", rr.EncodedImage(contents=sub.thumbnail, media_type="image/jpeg"))
            rec.log(f"topdown/reports/{i:03d}", rr.Points2D(_td(sub.position), radii=1.5,
                                                            colors=[(60, 220, 60) if sub.scored
                                                                    else (230, 60, 60)],
                                                            labels=[f"#{i} {sub.type}"]))
        self._posted = len(subs)
