"""Reading mine topologies (NIOSH edge lists) and DARPA artifact lists.

Edge list format (``assets/mines/niosh/*_edgelist.csv``)::

    FROM,TO,LENGTH,NOTES
    2,1,8.8,START

Node 1 is the staging area outside the mine, node 2 the entrance. NOTES is
free text; a ``floor=<type>`` token in it fixes that drift's floor. Every
mistake raises :class:`UserError` naming ``file:line: field``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import networkx as nx
import pydantic

from minequad.config import read_yaml, yaml_line
from minequad.errors import UserError

FLOOR_TYPES: tuple[str, ...] = ("concrete", "gravel", "rail", "ruts", "mud", "rubble")
ARTIFACT_TYPES: tuple[str, ...] = ("fire_extinguisher", "backpack", "drill", "cell_phone", "survivor")
HEADER = ("FROM", "TO", "LENGTH", "NOTES")
# Size bounds, so a typo (a length of 1e9) is refused instead of filling the memory or running for days.
# The NIOSH courses are about 2 km of drifts, 90 drifts and 20 artifacts within 400 m of their origin.
# A random 5 km mine with 200 artifacts takes about 40 s; laying out 150 listed drifts about a minute, and
# the layout grows steeply with the drift count (250 drifts: over 8 minutes).
MAX_TOTAL_LENGTH_M = 5000.0
MAX_DRIFTS = 150
MAX_ARTIFACTS = 200
MAX_POSITION_M = 2000.0


@dataclass
class TopoEdge:
    a: int
    b: int
    length_m: float
    notes: str = ""
    floor: str | None = None
    line: int = 0


@dataclass
class Topology:
    """A tunnel network as listed: node ids and drifts with their lengths (m)."""

    edges: list[TopoEdge]
    source: str = "random"
    nodes: list[int] = field(default_factory=list)

    def graph(self) -> nx.Graph:
        g = nx.Graph()
        g.add_nodes_from(self.nodes)
        for i, e in enumerate(self.edges):
            g.add_edge(e.a, e.b, length=e.length_m, index=i)
        return g

    @property
    def total_length_m(self) -> float:
        return float(sum(e.length_m for e in self.edges))


def _node_id(raw: str, path: Path, line: int, name: str) -> int:
    try:
        v = int(raw.strip())
    except ValueError:
        raise UserError(f"{path}:{line}: {name}: unknown node {raw.strip()!r} (node ids are integers)") \
            from None
    if v < 1:
        raise UserError(f"{path}:{line}: {name}: unknown node {v} (node ids start at 1)")
    return v


def parse_floor(notes: str, path: Path, line: int) -> str | None:
    for tok in notes.replace(";", " ").split():
        if tok.lower().startswith("floor="):
            f = tok.split("=", 1)[1].strip().lower()
            if f not in FLOOR_TYPES:
                raise UserError(f"{path}:{line}: NOTES: unknown floor type {f!r} "
                                f"(known: {', '.join(FLOOR_TYPES)})")
            return f
    return None


def read_text(path: Path) -> str:
    """A UTF-8 text file, without the byte-order mark spreadsheets write; other encodings are refused."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot read: {e.strerror}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise UserError(f"{path}:{line}: not UTF-8 text (byte 0x{data[e.start]:02x}); save it as UTF-8") \
            from None


def read_edgelist(path: Path | str) -> Topology:
    """Parse and validate an edge list; the graph must be connected and contain nodes 1 and 2."""
    path = Path(path)
    text = read_text(path)
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise UserError(f"{path}:1: header: empty file, expected {','.join(HEADER)}")
    head = tuple(c.strip().upper() for c in rows[0])
    if head[:3] != HEADER[:3] or len(head) > 4 or (len(head) == 4 and head[3] != "NOTES"):
        raise UserError(f"{path}:1: header: expected {','.join(HEADER)}, got {','.join(rows[0])!r}")
    edges: list[TopoEdge] = []
    seen: dict[tuple[int, int], int] = {}
    total = 0.0
    for ln, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < 3 or len(row) > 4:
            raise UserError(f"{path}:{ln}: row: expected 3 or 4 fields (FROM,TO,LENGTH[,NOTES]), "
                            f"got {len(row)}")
        a = _node_id(row[0], path, ln, "FROM")
        b = _node_id(row[1], path, ln, "TO")
        if a == b:
            raise UserError(f"{path}:{ln}: TO: drift from node {a} to itself")
        try:
            length = float(row[2])
        except ValueError:
            raise UserError(f"{path}:{ln}: LENGTH: not a number: {row[2].strip()!r}") from None
        if not (length > 0) or length != length or length == float("inf"):
            raise UserError(f"{path}:{ln}: LENGTH: must be a positive number of metres, got {row[2].strip()}")
        total += length
        if total > MAX_TOTAL_LENGTH_M:
            raise UserError(f"{path}:{ln}: LENGTH: drifts total {total:.0f} m up to this line, more than the "
                            f"{MAX_TOTAL_LENGTH_M:.0f} m a mine may have")
        if len(edges) == MAX_DRIFTS:
            raise UserError(f"{path}:{ln}: row: more than {MAX_DRIFTS} drifts")
        key = (min(a, b), max(a, b))
        if key in seen:
            raise UserError(f"{path}:{ln}: FROM,TO: duplicate edge {a}-{b} "
                            f"(first listed on line {seen[key]})")
        seen[key] = ln
        notes = row[3].strip() if len(row) > 3 else ""
        edges.append(TopoEdge(a, b, length, notes, parse_floor(notes, path, ln), ln))
    if not edges:
        raise UserError(f"{path}:2: row: no edges listed")
    nodes = sorted({e.a for e in edges} | {e.b for e in edges})
    for need, what in ((1, "staging area"), (2, "entrance")):
        if need not in nodes:
            raise UserError(f"{path}:2: FROM: node {need} ({what}) is not in any edge")
    topo = Topology(edges=edges, source=str(path), nodes=nodes)
    g = topo.graph()
    if not nx.is_connected(g):
        reach = nx.node_connected_component(g, 1)
        cut = next(e for e in edges if e.a not in reach)
        raise UserError(f"{path}:{cut.line}: FROM: graph is disconnected: node {cut.a} cannot be reached "
                        f"from the staging area (node 1)")
    return topo


def _known_type(v: str) -> str:
    if v not in ARTIFACT_TYPES:
        raise ValueError(f"unknown artifact type {v!r} (known: {', '.join(ARTIFACT_TYPES)})")
    return v


# for pydantic models of artifact lists and of mine.json
ArtifactType = Annotated[str, pydantic.AfterValidator(_known_type)]
Point = tuple[pydantic.FiniteFloat, pydantic.FiniteFloat, pydantic.FiniteFloat]


class _ArtifactItem(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid")
    type: ArtifactType
    position: Point

    @pydantic.field_validator("position")
    @classmethod
    def _near(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if (d := math.hypot(*v)) > MAX_POSITION_M:
            raise ValueError(f"{d:.0f} m from the course origin, more than {MAX_POSITION_M:.0f} m")
        return v


class _ArtifactFile(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid")
    frame_id: str | None = None  # in the DARPA SubT files; not used here
    marker_color: list[float] | None = None
    artifacts: list[_ArtifactItem] = pydantic.Field(min_length=1, max_length=MAX_ARTIFACTS)


@dataclass
class ArtifactSpec:
    type: str
    position: tuple[float, float, float]  # in the source's (DARPA) frame


def read_artifacts(path: Path | str) -> list[ArtifactSpec]:
    """Parse a DARPA artifact list (``artifacts: [{type, position: [x, y, z]}]``)."""
    path = Path(path)
    read_text(path)  # refuses a non-UTF-8 file with its line before YAML sees it
    raw, text = read_yaml(path)
    if not isinstance(raw, dict):
        raise UserError(f"{path}:1: artifacts: expected a mapping with an 'artifacts' list")
    try:
        parsed = _ArtifactFile.model_validate(raw)
    except pydantic.ValidationError as e:
        first = e.errors()[0]
        loc = tuple(first["loc"])
        # point at the item, not at pydantic's internal tuple index
        while loc and isinstance(loc[-1], int) and len(loc) > 2:
            loc = loc[:-1]
        line = yaml_line(text, loc)
        fieldname = ".".join(str(p) for p in loc)
        msg = first["msg"].removeprefix("Value error, ")
        if first["type"] == "extra_forbidden":
            known = _ArtifactItem.model_fields if len(loc) > 1 else _ArtifactFile.model_fields
            msg = f"unknown field (known: {', '.join(known)})"
        elif fieldname.endswith("position"):
            msg = f"expected [x, y, z] in metres ({msg})"
        raise UserError(f"{path}:{line or 1}: {fieldname}: {msg}") from None
    return [ArtifactSpec(a.type, tuple(float(c) for c in a.position)) for a in parsed.artifacts]
