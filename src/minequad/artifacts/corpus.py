"""The detector's corpus: many random mines, split by mine into train / validation / test.

A frame of one mine says a lot about the next frame of the same mine (the same rock, lights and
artifact placements), so frames are never split, mines are. Every mine of the corpus is named by
its split and seed and its generator settings are drawn from that seed: drift length, width,
height, roughness and a floor kind it favours (each floor kind leads in some training mines), on
the two random presets' scales (``small`` ~300 m, ``random-2km``'s longer drifts). The NIOSH
courses (both artifact lists) and the random ``test`` mines are test only: ``build`` renders
them into ``test/`` and training refuses any file outside ``train/`` and ``val/``.

Beside each ``<split>/<name>.npz`` a ``<name>.json`` records the mine's split, seed, settings and
frame count; ``build`` skips mines already rendered (resumable, and several builds of different
splits may run at once).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from minequad.errors import UserError

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
# seeds per split: train and val mines never share a seed with each other or with test
SEEDS = {"train": range(1000, 1030), "val": range(2000, 2006), "test": range(3000, 3002)}
TEST_PRESETS = ("niosh-ex", "niosh-sr", "niosh-ex-b", "niosh-sr-b")
FLOOR_KINDS = ("concrete", "gravel", "rail", "ruts", "mud", "rubble")


@dataclass(frozen=True)
class CorpusMine:
    name: str
    split: str
    preset: str | None  # a laid-out course, else a random mine from ``config``
    config: dict


def random_config(seed: int) -> dict:
    """Mine generator settings drawn from ``seed`` (one favoured floor kind, sizes across the
    presets' range)."""
    rng = np.random.default_rng(seed)
    floor = FLOOR_KINDS[seed % len(FLOOR_KINDS)]
    weights = {f: 0.6 for f in FLOOR_KINDS} | {floor: 3.0}
    w0 = float(rng.uniform(2.5, 4.0))
    h0 = float(rng.uniform(2.0, 3.0))
    return {
        "seed": int(seed),
        "length_m": float(rng.choice([250.0, 350.0, 450.0, 700.0])),
        "voxel_m": 0.45,
        "width_min_m": round(w0, 2), "width_max_m": round(min(6.0, w0 + rng.uniform(1.0, 2.0)), 2),
        "height_min_m": round(h0, 2), "height_max_m": round(min(6.0, h0 + rng.uniform(0.8, 1.5)), 2),
        "rough_m": round(float(rng.uniform(0.05, 0.2)), 3),
        "n_artifacts": 12,
        "floor_weights": weights,
    }


def corpus_mines(splits: tuple[str, ...] = SPLITS) -> list[CorpusMine]:
    out = []
    for split in splits:
        if split not in SPLITS:
            raise UserError(f"split {split!r}: known splits are {', '.join(SPLITS)}")
        out += [CorpusMine(f"{split}{s}", split, None, random_config(s)) for s in SEEDS[split]]
        if split == "test":
            out += [CorpusMine(p, "test", p, {}) for p in TEST_PRESETS]
    return out


def generate_mine(m: CorpusMine, out: Path) -> None:
    from minequad.config import load_config
    from minequad.worlds.mine import MineConfig, generate, load_preset, write_mine

    topology = artifacts = None
    overrides = dict(m.config)
    if m.preset is not None:
        topology, artifacts, p_cfg = load_preset(m.preset)
        overrides = p_cfg | overrides
    cfg = load_config(MineConfig, None, [f"{k}={json.dumps(v)}" for k, v in overrides.items()])
    write_mine(generate(cfg, topology, artifacts), out)


def build(out: Path, splits: tuple[str, ...], views: int, negatives: int, size: tuple[int, int],
          keep_mines: bool = False, shard: tuple[int, int] = (0, 1)) -> dict[str, dict]:
    """Generate and render every mine of ``splits`` under ``out`` (``out/<split>/<name>.npz`` and
    its ``.json``); returns name -> record. Mines are deleted once rendered unless ``keep_mines``.
    ``shard`` (k, n): only every n-th mine from the k-th, so n builds can share the work."""
    import shutil

    from minequad.artifacts.dataset import render_mine

    records = {}
    for i, m in enumerate(corpus_mines(splits)):
        if i % shard[1] != shard[0]:
            continue
        npz, meta = out / m.split / f"{m.name}.npz", out / m.split / f"{m.name}.json"
        if npz.is_file() and meta.is_file():
            records[m.name] = json.loads(meta.read_text())
            continue
        mine_dir = out / "mines" / m.name
        if not (mine_dir / "mine.json").is_file():
            generate_mine(m, mine_dir)
        seed = int(m.config.get("seed", 0)) + 17 * i  # the render seed: the same corpus from the same code
        frames = render_mine(mine_dir, views, negatives, size, seed)
        frames.save(npz.with_suffix(".part.npz"))
        npz.with_suffix(".part.npz").replace(npz)  # whole or absent, whoever else builds
        records[m.name] = {"name": m.name, "split": m.split, "preset": m.preset, "config": m.config,
                           "frames": len(frames), "render_seed": seed, "views": views, "negatives": negatives}
        meta.write_text(json.dumps(records[m.name], indent=1))
        log.info("%s (%s): %d frames", m.name, m.split, len(frames))
        if not keep_mines and m.split != "test":
            shutil.rmtree(mine_dir)
    return records


def split_files(corpus: Path, split: str) -> list[Path]:
    """The ``.npz`` files of one split of a built corpus (UserError if there are none)."""
    if split not in SPLITS:
        raise UserError(f"split {split!r}: known splits are {', '.join(SPLITS)}")
    files = sorted(p for p in (Path(corpus) / split).glob("*.npz") if p.with_suffix(".json").is_file())
    if not files:
        raise UserError(f"{corpus}: no {split} mines rendered (build them with `minequad artifacts corpus`)")
    return files
