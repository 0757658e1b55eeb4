"""``minequad artifacts``: render a training set, train ERFNet, run the detector on a mine.

- ``corpus --out DIR``: many random mines rendered, split by mine into train / val / test.
- ``train --corpus DIR --out CKPT``: training on train, model selection on val.
- ``pack A.pt B.pt --out CKPT``: models trained separately into one checkpoint.
- ``calibrate --corpus DIR --out JSON``: the reports' confidence, fitted on missions in the val mines.
- ``detect --mine DIR``: place the robot along the drifts and print what it reports.
- ``export-onnx --out DIR``: the checkpoint's networks as ONNX files for the robot's Jetson.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from minequad.errors import UserError

app = typer.Typer(help="Artifact detection: corpus, train, detect.", add_completion=False,
                  pretty_exceptions_enable=False)
console = Console()
log = logging.getLogger(__name__)


@app.callback()
def _group() -> None:
    """Artifact detection: corpus, train, detect."""


def _mine_dir(p: Path) -> Path:
    if not (p / "mine.json").is_file():
        raise UserError(f"{p}: not a mine directory (no mine.json); make one with `minequad mine generate`")
    return p


@app.command()
def corpus(
    out: Annotated[Path, typer.Option(help="Corpus directory (train/, val/, test/).")],
    splits: Annotated[str, typer.Option(help="Comma list of splits to build: train, val, test.")]
    = "train,val,test",
    views: Annotated[int, typer.Option(help="Frames looking at artifacts, per mine.")] = 110,
    negatives: Annotated[int, typer.Option(help="Frames at random poses, per mine.")] = 40,
    keep_mines: Annotated[bool, typer.Option(help="Keep the generated train/val mines.")] = False,
    shard: Annotated[str, typer.Option(help="K/N: build every N-th mine from the K-th (N builds at once).")]
    = "0/1",
) -> None:
    """Generate the corpus's mines and render them, split by mine (resumable: done mines are skipped)."""
    from minequad.artifacts.config import SegmenterConfig
    from minequad.artifacts.corpus import build

    names = tuple(s.strip() for s in splits.split(",") if s.strip())
    if views < 0 or negatives < 0 or views + negatives == 0:
        raise UserError(f"--views {views} / --negatives {negatives}: need at least one frame, none negative")
    try:
        k, n = (int(v) for v in shard.split("/"))
        if not 0 <= k < n:
            raise ValueError
    except ValueError:
        raise UserError(f"--shard {shard!r}: want K/N with 0 <= K < N, e.g. 1/2") from None
    records = build(out, names, views, negatives, SegmenterConfig().size, keep_mines, (k, n))
    by = {s: [m for m in records.values() if m["split"] == s] for s in names}
    for s, ms in by.items():
        console.print(f"{s}: {len(ms)} mines, {sum(m['frames'] for m in ms)} frames")


@app.command()
def train(
    corpus: Annotated[Path, typer.Option(help="Corpus from `artifacts corpus`: trains on train/, "
                                              "selects on val/.")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write.")],
    variants: Annotated[str, typer.Option(help="Comma list: rgb_ir (RGB + IR), rgb (RGB only).")] = "rgb_ir",
    iters: Annotated[int, typer.Option(help="Training iterations per variant.")] = 1000,
    width: Annotated[float, typer.Option(help="ERFNet width multiplier (1 = the paper's 16/64/128).")] = 0.5,
    arch: Annotated[str, typer.Option(help="erfnet (ours) or lraspp (the peer: LR-ASPP MobileNetV3-Large).")]
    = "erfnet",
    loss: Annotated[str, typer.Option(help="balanced (per-class means) or weighted (class-weighted CE).")]
    = "balanced",
    augment: Annotated[bool, typer.Option(help="Field augmentations (scale, light, noise, blur, occluders, "
                                               "distractors).")] = True,
    val_every: Annotated[int, typer.Option(help="Validate (and save the resumable state) this often.")] = 250,
    val_frames: Annotated[int, typer.Option(help="Validation frames used (evenly spread).")] = 240,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    threads: Annotated[int, typer.Option(help="CPU threads.")] = 1,
    init: Annotated[Path | None, typer.Option(help="Start from this checkpoint's weights.")] = None,
) -> None:
    """Train ERFNet variants on the corpus's train mines, keep the weights that do best on its
    validation mines, and write them into one checkpoint. Resumable: a run stopped part way
    continues from ``OUT.<variant>.state`` when started again with the same command."""
    import shlex
    import sys

    import torch

    from minequad.artifacts.corpus import split_files
    from minequad.artifacts.dataset import Frames
    from minequad.artifacts.segment import ARCHS, load_model, save_checkpoint
    from minequad.artifacts.train import LOSSES, subset
    from minequad.artifacts.train import train as run

    names = [v.strip() for v in variants.split(",") if v.strip()]
    chans = {"rgb_ir": 4, "rgb": 3}
    bad = [v for v in names if v not in chans]
    if bad or not names:
        raise UserError(f"--variants: unknown {', '.join(bad) or '(empty)'}; known: rgb_ir, rgb")
    if iters < 1 or not 0 < width <= 2 or val_every < 1 or val_frames < 1:
        raise UserError(f"--iters {iters}, --val-every {val_every} and --val-frames {val_frames} "
                        f"must be >= 1 and --width {width} in (0, 2]")
    if loss not in LOSSES:
        raise UserError(f"--loss {loss!r}: known {', '.join(LOSSES)}")
    if arch not in ARCHS:
        raise UserError(f"--arch {arch!r}: known {', '.join(ARCHS)}")
    train_files, val_files = split_files(corpus, "train"), split_files(corpus, "val")
    try:
        frames, val = Frames.load(train_files), subset(Frames.load(val_files), val_frames)
    except (OSError, KeyError, ValueError) as e:
        raise UserError(f"{corpus}: a corpus file does not load ({e})") from None
    torch.set_num_threads(threads)
    command = "minequad artifacts " + " ".join(shlex.quote(a) for a in sys.argv[sys.argv.index("train"):])
    models = {}
    for v in names:
        start, before = load_model(init, v, torch.device("cpu")) if init is not None else (None, None)
        if start is not None and (start.width != width or type(start).__name__.lower() != arch):
            raise UserError(f"{init}: model {v!r} is {type(start).__name__} of width {start.width}, "
                            f"not --arch {arch} --width {width}")
        state = out.with_name(f"{out.name}.{v}.state")
        net, record = run(frames, chans[v], width, iters, seed=seed, init=start, val=val, val_every=val_every,
                          loss=loss, augmented=augment, state=state, arch=arch)
        record.update(command=command, train_mines=[p.stem for p in train_files],
                      val_mines=[p.stem for p in val_files])
        if before is not None:
            record["init"] = {"file": init.name, "meta": before}
        models[v] = {"model": net, "meta": record}
        console.print(f"{v}: loss {record['loss_first']:.3f} -> {record['loss_last']:.3f} "
                      f"in {record['cpu_s']:.0f} s CPU; validation mIoU {record['val_miou']} "
                      f"(iteration {record['selected_iter']})")
    save_checkpoint(out, models)
    console.print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


@app.command()
def calibrate(
    corpus: Annotated[Path, typer.Option(help="Corpus from `artifacts corpus`: its val/ mines are run.")],
    out: Annotated[Path, typer.Option(help="Calibration file to write (JSON).")],
    work: Annotated[Path, typer.Option(help="Directory for the missions (resumable: done ones are kept).")],
    checkpoint: Annotated[Path | None, typer.Option(help="Detector checkpoint (default: the config's).")]
    = None,
    variants: Annotated[str, typer.Option(help="Comma list: rgb_ir (thermal on), rgb (thermal off).")]
    = "rgb_ir,rgb",
    duration: Annotated[float, typer.Option(help="Simulated seconds per mission.")] = 150.0,
    robots: Annotated[int, typer.Option(help="Robots per mission.")] = 1,
) -> None:
    """Fit the reports' confidence on the corpus's validation mines: a mission in each, its clusters
    labelled by the ground truth after the run, a logistic model per detector variant."""
    from minequad.artifacts import confidence
    from minequad.artifacts.calibrate import bluetooth_rows, fit_variant, mission_clusters, save_rows
    from minequad.artifacts.corpus import CorpusMine, generate_mine, split_files

    names = [v.strip() for v in variants.split(",") if v.strip()]
    bad = [v for v in names if v not in ("rgb_ir", "rgb")]
    if bad or not names:
        raise UserError(f"--variants: unknown {', '.join(bad) or '(empty)'}; known: rgb_ir, rgb")
    if not duration > 0 or not 1 <= robots <= 8:
        raise UserError(f"--duration {duration} must be positive and --robots {robots} in 1..8")
    if checkpoint is not None and not checkpoint.is_file():
        raise UserError(f"--checkpoint {checkpoint}: no such file")
    overrides = [] if checkpoint is None else [f"artifacts.segmenter.checkpoint={checkpoint.resolve()}"]
    models, figures = {}, {}
    for v in names:
        rows = []
        for npz in split_files(corpus, "val"):
            rec = json.loads(npz.with_suffix(".json").read_text())
            part = work / v / f"{rec['name']}.jsonl"
            if not part.is_file():
                mine_dir = work / "mines" / rec["name"]
                if not (mine_dir / "mine.json").is_file():
                    generate_mine(CorpusMine(rec["name"], rec["split"], rec["preset"], rec["config"]),
                                  mine_dir)
                extra = [] if v == "rgb_ir" else ["sim.thermal.enabled=false"]
                run_dir = work / v / rec["name"]
                if run_dir.exists():
                    shutil.rmtree(run_dir)  # an interrupted mission starts again
                save_rows(part, mission_clusters(mine_dir, run_dir, duration, overrides + extra, robots))
            got = [json.loads(line) for line in part.read_text().splitlines() if line.strip()]
            console.print(f"{v} {rec['name']}: {len(got)} clusters, {sum(r['scores'] for r in got)} scoring")
            rows += got
        try:
            models[v], figures[v] = fit_variant(rows)
        except ValueError as e:
            raise UserError(f"{v}: {e}") from None
        models[v].meta.update(val_mines=sorted({r["mine"] for r in rows}), duration_s=duration, robots=robots,
                              checkpoint=str(checkpoint or "default"))
        console.print(f"{v}: Brier {figures[v]['brier']} (the paper's ratio: {figures[v]['brier_ratio']}); "
                      f"reliability {figures[v]['reliability']}")
    # phones by their Bluetooth signal: every finished mission's basestation, whichever variant ran it
    bt = []
    for part in sorted(work.glob("*/*.jsonl")):
        db_path = part.with_suffix("") / "db" / "basestation.sqlite"
        mine_json = work / "mines" / part.stem / "mine.json"
        if db_path.is_file() and mine_json.is_file():
            bt += bluetooth_rows(db_path, json.loads(mine_json.read_text()))
    if len({r["scores"] for r in bt}) == 2:
        sig = confidence.SignalCalibration.fit(np.array([r["rssi_dbm"] for r in bt]),
                                               np.array([r["scores"] for r in bt], float))
        models["bluetooth"] = sig
        console.print(f"bluetooth: {len(bt)} phones heard, {sum(r['scores'] for r in bt)} within 5 m; "
                      "P at -50/-60/-70 dBm: "
                      f"{', '.join(f'{sig.probability(v):.2f}' for v in (-50, -60, -70))}")
    else:
        console.print(f"bluetooth: {len(bt)} phones heard, not both outcomes: no Bluetooth calibration")
    confidence.save(out, models, {"command": "minequad artifacts calibrate", "corpus": str(corpus)})
    console.print(f"wrote {out}")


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
    sources: Annotated[list[str], typer.Argument(help="Checkpoints to merge (later ones win); "
                                                      "FILE@VARIANT=NAME stores FILE's VARIANT as NAME.")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write.")],
) -> None:
    """Merge models trained separately (e.g. ours and the RGB baseline) into one checkpoint."""
    from minequad.artifacts.segment import pack as run

    paths, rename = [], {}
    for item in sources:
        path, _, spec = item.partition("@")
        p = Path(path)
        if not p.is_file():
            raise UserError(f"{p}: no such checkpoint")
        if spec:
            old, eq, new = spec.partition("=")
            if not eq or not old or not new:
                raise UserError(f"{item}: want FILE@VARIANT=NAME")
            rename.setdefault(p, {})[old] = new
        paths.append(p)
    names = run(out, paths, rename)
    console.print(f"wrote {out}: {', '.join(names)} ({out.stat().st_size / 1e6:.2f} MB)")


@app.command("export-onnx")
def export_onnx(
    out: Annotated[Path, typer.Option(help="Directory for <variant>.onnx (artifacts.segmenter.onnx).")],
    checkpoint: Annotated[Path | None, typer.Option(help="Detector checkpoint (default: the config's).")]
    = None,
    variants: Annotated[str, typer.Option(help="Comma list of the checkpoint's models (default: all).")] = "",
    size: Annotated[str, typer.Option(help="Network input WxH (default: the config's).")] = "",
) -> None:
    """Export the checkpoint's networks to ONNX (opset 17, batch norms folded, fixed size, free batch)
    and check each against torch on onnxruntime's CPU provider where onnxruntime is installed."""
    import importlib.util

    from minequad.artifacts.config import SegmenterConfig
    from minequad.artifacts.onnx_export import export_all

    cfg = SegmenterConfig()
    ckpt = checkpoint or cfg.checkpoint
    try:
        wh = tuple(int(v) for v in size.lower().split("x")) if size else cfg.size
        if len(wh) != 2 or wh[0] < 8 or wh[1] < 8 or wh[0] % 8 or wh[1] % 8:
            raise ValueError
    except ValueError:
        raise UserError(f"--size {size!r}: want WxH, multiples of 8, e.g. 336x192") from None
    names = [v.strip() for v in variants.split(",") if v.strip()] or None
    files = export_all(ckpt, out, wh, names)  # type: ignore[arg-type]
    check = importlib.util.find_spec("onnxruntime") is not None
    for f in files:
        line = f"wrote {f} ({f.stat().st_size / 1e6:.2f} MB)"
        if check:
            diff, agree = _check_onnx(ckpt, f, wh)  # type: ignore[arg-type]
            line += f"; onnxruntime CPU vs torch: max |logit diff| {diff:.2e}, argmax agreement {agree:.5f}"
        console.print(line)


def _check_onnx(checkpoint: Path, path: Path, size: tuple[int, int]) -> tuple[float, float]:
    """Max abs logit difference and argmax agreement of the file on onnxruntime's CPU provider against the
    torch segmenter, on one random dark image (and IR) at the network size."""
    import torch

    from minequad.artifacts.onnx_runtime import OrtSegmenter
    from minequad.artifacts.segment import Segmenter

    variant = path.stem
    ref, got = Segmenter(checkpoint, variant), OrtSegmenter(path, variant, size=size)
    rng = np.random.default_rng(0)
    w, h = size
    rgb = rng.integers(0, 90, (h, w, 3), dtype=np.uint8)
    ir = rng.normal(13.0, 6.0, (h, w)).astype(np.float32)
    a, b = ref.logits(rgb, ir).cpu(), got.logits(rgb, ir)
    return float((a - b).abs().max()), float((a.argmax(0) == b.argmax(0)).to(torch.float32).mean())
