"""``minequad artifacts``: render a training set, train ERFNet, run the detector on a mine.

- ``dataset --mine DIR ... --out FILE_PREFIX``: simulator frames (see :mod:`minequad.artifacts.dataset`).
- ``train --data NPZ ... --out CKPT``: class-balanced cross-entropy training.
- ``pack A.pt B.pt --out CKPT``: models trained separately into one checkpoint.
- ``detect --mine DIR``: place the robot along the drifts and print what it reports.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from minequad.errors import UserError

app = typer.Typer(help="Artifact detection: dataset, train, detect.", add_completion=False,
                  pretty_exceptions_enable=False)
console = Console()
log = logging.getLogger(__name__)


@app.callback()
def _group() -> None:
    """Artifact detection: dataset, train, detect."""


def _mine_dir(p: Path) -> Path:
    if not (p / "mine.json").is_file():
        raise UserError(f"{p}: not a mine directory (no mine.json); make one with `minequad mine generate`")
    return p


@app.command()
def dataset(
    mine: Annotated[list[Path], typer.Option(help="Mine directory (repeatable); one .npz each.")],
    out: Annotated[Path, typer.Option(help="Output directory for the .npz files.")],
    views: Annotated[int, typer.Option(help="Frames looking at artifacts, per mine.")] = 150,
    negatives: Annotated[int, typer.Option(help="Frames at random poses, per mine.")] = 50,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Render training frames (RGB + registered IR + labels + depth) in each mine."""
    from minequad.artifacts.config import SegmenterConfig
    from minequad.artifacts.dataset import render_mine

    if views < 0 or negatives < 0 or views + negatives == 0:
        raise UserError(f"--views {views} / --negatives {negatives}: need at least one frame, none negative")
    size = SegmenterConfig().size
    for i, m in enumerate(mine):
        frames = render_mine(_mine_dir(m), views, negatives, size, seed + i)
        path = out / f"{m.name}.npz"
        frames.save(path)
        console.print(f"wrote {path}: {len(frames)} frames")


@app.command()
def train(
    data: Annotated[list[Path], typer.Option(help="Training .npz from `artifacts dataset` (repeatable).")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write.")],
    variants: Annotated[str, typer.Option(help="Comma list: rgb_ir (RGB + IR), rgb (baseline).")] = "rgb_ir",
    iters: Annotated[int, typer.Option(help="Training iterations per variant.")] = 1000,
    width: Annotated[float, typer.Option(help="ERFNet width multiplier (1 = the paper's 16/64/128).")] = 0.5,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    threads: Annotated[int, typer.Option(help="CPU threads.")] = 1,
    init: Annotated[Path | None, typer.Option(help="Start from this checkpoint's weights.")] = None,
) -> None:
    """Train ERFNet variants on the same frames and write them into one checkpoint."""
    import shlex
    import sys

    import torch

    from minequad.artifacts.dataset import Frames
    from minequad.artifacts.segment import save_checkpoint
    from minequad.artifacts.train import train as run

    names = [v.strip() for v in variants.split(",") if v.strip()]
    chans = {"rgb_ir": 4, "rgb": 3}
    bad = [v for v in names if v not in chans]
    if bad or not names:
        raise UserError(f"--variants: unknown {', '.join(bad) or '(empty)'}; known: rgb_ir, rgb")
    if iters < 1 or not 0 < width <= 2:
        raise UserError(f"--iters {iters} must be >= 1 and --width {width} in (0, 2]")
    for p in data:
        if not p.is_file():
            raise UserError(f"{p}: no such dataset file")
    try:
        frames = Frames.load(list(data))
    except (OSError, KeyError, ValueError) as e:
        raise UserError(f"{', '.join(map(str, data))}: not artifact datasets ({e})") from None
    torch.set_num_threads(threads)
    command = "minequad artifacts " + " ".join(shlex.quote(a) for a in sys.argv[sys.argv.index("train"):])
    models = {}
    from minequad.artifacts.segment import load_model

    for v in names:
        start, before = load_model(init, v, torch.device("cpu")) if init is not None else (None, None)
        if start is not None and start.width != width:
            raise UserError(f"{init}: model {v!r} has width {start.width}, not --width {width}")
        net, record = run(frames, chans[v], width, iters, seed=seed, init=start)
        record.update(command=command, data=[p.name for p in data])
        if before is not None:
            record["init"] = {"file": init.name, "meta": before}
        models[v] = {"model": net, "meta": record}
        console.print(f"{v}: loss {record['loss_first']:.3f} -> {record['loss_last']:.3f} "
                      f"in {record['cpu_s']:.0f} s CPU")
    save_checkpoint(out, models)
    console.print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


@app.command()
def detect(
    mine: Annotated[Path, typer.Option(help="Mine directory.")],
    per_type: Annotated[int, typer.Option(help="Artifacts of each type to walk past.")] = 1,
    config: Annotated[Path | None, typer.Option(help="Config (default configs/artifacts.yaml).")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="Config override key=value (repeatable).")] = [],  # noqa: B006
    seed: Annotated[int, typer.Option(help="Random seed (sensors, artifact choice).")] = 0,
) -> None:
    """Walk the robot past artifacts and print its reports, scored the DARPA way (5 m, same type)."""
    import json

    from rich.table import Table

    from minequad.artifacts.config import ArtifactsConfig
    from minequad.artifacts.evaluate import node_reports, phone_errors, pick_artifacts, score, walk_past
    from minequad.artifacts.node import ArtifactNode
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.config import load_config
    from minequad.runtime import Bus

    if per_type < 1:
        raise UserError(f"--per-type {per_type}: must be >= 1")
    if config is not None and not config.is_file():
        raise UserError(f"{config}: no such config file")
    default = Path("configs/artifacts.yaml")
    cfg = load_config(ArtifactsConfig, config or (default if default.is_file() else None), list(set_))
    meta = json.loads((_mine_dir(mine) / "mine.json").read_text())
    chosen = pick_artifacts(meta, per_type, seed)
    if not chosen:
        raise UserError(f"{mine}/mine.json: no artifacts placed on drifts to walk past")
    sim = SimBackendConfig(seed=seed).only(["stereo", "thermal", "segmentation", "bluetooth"])
    backend = SimBackend.from_mine(mine, 1, "kinematic", sim)
    try:
        node = ArtifactNode(backend, "robot1", Bus(), cfg)
        res = walk_past(mine, [node], backend, chosen)
    finally:
        backend.close()
    table = Table("id", "type", "x", "y", "z", "confidence", "keyframe")
    for r in node.reports.values():
        p = node.map_position(r)
        table.add_row(r.id, r.type, *(f"{v:.2f}" for v in p), f"{r.confidence:.2f}", str(r.keyframe))
    console.print(table)
    out = score(node_reports(node), meta, res.in_view)
    out["phone_error_m"] = phone_errors(node, meta)
    out["frames"], out["ms_per_frame"] = res.frames, 1000 * float(np.mean(node.infer_s or [0.0]))
    console.print_json(json.dumps(out))


@app.command()
def pack(
    sources: Annotated[list[Path], typer.Argument(help="Checkpoints to merge (later ones win).")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write.")],
) -> None:
    """Merge models trained separately (e.g. ours and the RGB baseline) into one checkpoint."""
    from minequad.artifacts.segment import pack as run

    for s in sources:
        if not s.is_file():
            raise UserError(f"{s}: no such checkpoint")
    names = run(out, list(sources))
    console.print(f"wrote {out}: {', '.join(names)} ({out.stat().st_size / 1e6:.2f} MB)")
