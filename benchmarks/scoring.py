"""Scoring benchmark: the detector on test mines, and the team's DARPA score through the command post.

1. Segmentation on the corpus's **test** mines (``minequad.artifacts.corpus``: two unseen random
   mines and the NIOSH EX and SR courses, none used in training or model selection), rendered as the
   corpus renders (views of artifacts from 1-15 m and random poses). Per-class IoU over all pixels and
   mIoU over the artifact classes for every model in the robot's checkpoint: ERFNet (the paper's
   network) and the peer, LR-ASPP on MobileNetV3-Large (no pretrained weights), both trained the same
   way on the same corpus (augmentations, loss, iterations, seed, selection on the validation mines)
   on RGB + registered IR, and the RGB-only model; the robot runs whichever won on validation
   (``robot_runs``). CPU ms per frame: 1 thread, the network as the robot runs it, minimum of 10.
2. End to end, with the mapper's poses and the real team stack: 3-robot team missions with detection
   on, in two unseen random mines and on NIOSH EX, each short enough to fit minutes (``--duration``),
   the basestation's report manager submitting through DARPA's command post surrogate over HTTP under
   the run's budget (two reports per artifact in the mine). Per mission and summed: ``artifacts_seen``
   (a ZED saw >= 50 px of it within 15 m, by ground truth), ``reports_submitted``, ``score``,
   ``precision`` = score / reports, ``mean_error_m`` of the scored reports. Baseline in the same run:
   the same stream of clusters (every basestation refresh of the mission, replayed) submitted the way
   a flood does it, every cluster in the order it appears, under the same budget, to a second command
   post with the same ground truth, budget and clock; and, to measure the holding back, the live
   policy without it (everything from the floor confidence at once), and the live policy itself
   replayed (it must score what it scored live).

Targets: precision >= 0.6; score >= 0.7 x artifacts_seen; never above budget; score above the
baseline's. Prints one JSON object as its last line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from minequad.artifacts.config import ArtifactsConfig, SegmenterConfig  # noqa: E402
from minequad.artifacts.corpus import corpus_mines, generate_mine  # noqa: E402
from minequad.artifacts.dataset import Frames, render_mine  # noqa: E402
from minequad.artifacts.segment import Segmenter  # noqa: E402
from minequad.artifacts.train import miou  # noqa: E402
from minequad.basestation.config import ReportsConfig  # noqa: E402
from minequad.basestation.reports import ReportManager, command_post_submitter  # noqa: E402
from minequad.basestation.scoring import truth_from_mine  # noqa: E402
from minequad.darpa.client import CommandPostClient  # noqa: E402
from minequad.darpa.post import CommandPost  # noqa: E402
from minequad.darpa.server import serve  # noqa: E402
from minequad.messages import ARTIFACT_CLASSES  # noqa: E402
from minequad.runconfig import load_run_config  # noqa: E402
from minequad.team import mission as tm  # noqa: E402

SEG_MINES = ("test3000", "test3001", "niosh-ex", "niosh-sr")
E2E_MINES = ("test3000", "test3001", "niosh-ex")


def _mine(work: Path, name: str) -> Path:
    d = work / "mines" / name
    if not (d / "mine.json").is_file():
        m = next(m for m in corpus_mines(("test",)) if m.name == name)
        generate_mine(m, d)
    return d


def test_frames(work: Path, views: int, negatives: int) -> Frames:
    size = SegmenterConfig().size
    parts = []
    for i, name in enumerate(SEG_MINES):
        f = work / "frames" / f"{name}_{views}_{negatives}.npz"
        if not f.is_file():
            render_mine(_mine(work, name), views, negatives, size, 7000 + i).save(f)
        parts.append(f)
    return Frames.load(parts)


def segmentation(frames: Frames, models: dict[str, tuple[Path, str]]) -> dict:
    out = {}
    for name, (path, variant) in models.items():
        s = Segmenter(path, variant, threads=1)
        ir = frames.ir.astype(np.float32) if s.uses_ir else None
        pred = np.concatenate([s.predict(frames.rgb[i:i + 8], None if ir is None else ir[i:i + 8])
                               for i in range(0, len(frames), 8)])
        m, per = miou(pred, frames.label)
        times = []
        for _ in range(10):
            t = time.process_time()
            s.predict(frames.rgb[0], None if ir is None else ir[0])
            times.append(time.process_time() - t)
        out[name] = {"arch": s.meta.get("arch", "erfnet"), "in_channels": s.model.in_channels,
                     "miou": round(m, 4), "iou": dict(zip(ARTIFACT_CLASSES, per, strict=True)),
                     "ms_per_frame": round(1000 * min(times), 1), "val_miou": s.meta.get("val_miou")}
    return out


def mission(mine_dir: Path, out: Path, duration: float, overrides: list[str]) -> dict:
    cfg = load_run_config("team", None, ["artifacts.enabled=true", *overrides])
    team = tm.build(mine_dir, cfg, out, 3, workers=None, run_s=duration)
    team.base.reports.history = []
    try:
        tm.run(team, duration)
        rep = tm.report(team)
        history = team.base.reports.history
        live = team.base.reports.cfg
        truth = truth_from_mine(team.mine.meta)
        # the same clusters at the same times under other policies, each to its own command post
        replays = {name: replay(history, truth, team.darpa.post.budget, duration, team.t0, cfg)
                   for name, cfg in (("baseline", ReportsConfig(policy="every_cluster")),
                                     ("no_holding_back", live.model_copy(
                                         update={"submit_confidence": live.floor_confidence})),
                                     ("ranked_replayed", live))}
    finally:
        team.close()
    out = {"mine": mine_dir.name, "sim_s": rep["sim_s"], "wall_s": rep["wall_s"], "budget": rep["budget"],
           "artifacts_in_mine": rep["artifacts_in_mine"], "artifacts_seen": rep["artifacts_seen"],
           "reports_submitted": rep["reports_submitted"], "score": rep["score"],
           "precision": rep["precision"],
           "mean_error_m": rep["mean_error_m"], "clusters": rep["basestation"]["reports"],
           "clusters_scoring": rep["basestation"]["clusters_scoring"]}
    for name, post in replays.items():
        errs = [e["error_m"] for e in post.log if e["scored"]]
        out[f"{name}_score"], out[f"{name}_reports"] = post.score, post.reports
        out[f"{name}_mean_error_m"] = round(float(np.mean(errs)), 2) if errs else None
    return out


def replay(history: list, truth: list, budget: int, duration: float, t0: float,
           cfg: ReportsConfig) -> CommandPost:
    """A report manager of policy ``cfg`` fed a mission's recorded updates, reporting over HTTP to a
    command post of its own (same truth, budget and run clock); that command post, once done."""
    clock = {"t": 0.0}
    post = CommandPost(truth, budget, duration, clock=lambda: clock["t"])
    server = serve(post, "replay")
    client = CommandPostClient(server.url, "replay")
    try:
        m = ReportManager(command_post_submitter(client), budget, duration, cfg)
        for clusters, t, over in history:
            clock["t"] = t - t0
            m.update(clusters, t, over)
    finally:
        client.close()
        server.close()
    return post


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, help="cache for the test mines and frames (default: a temp dir)")
    ap.add_argument("--views", type=int, default=40, help="test frames looking at artifacts, per mine")
    ap.add_argument("--negatives", type=int, default=10, help="test frames at random poses, per mine")
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds per mission")
    ap.add_argument("--mines", default=",".join(E2E_MINES), help="missions: comma list of test mines")
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.mkdtemp(prefix="minequad_bench_scoring_")
        work = Path(tmp)
    ckpt = ArtifactsConfig().segmenter.checkpoint
    frames = test_frames(work, args.views, args.negatives)
    # every model in the robot's checkpoint: rgb_ir (what the robot runs with a Boson), rgb (without),
    # and whichever network lost the selection on the validation mines (kept for this comparison)
    variants = list(torch.load(ckpt, map_location="cpu", weights_only=True)["models"])
    seg = segmentation(frames, {v: (ckpt, v) for v in variants})
    arch = {v: seg[v]["arch"] for v in variants}
    print(json.dumps({"segmentation": seg, "test_frames": len(frames)}), flush=True)
    missions = []
    # the robots leave 10 s apart, each with time to get back
    overrides = ["team.robots=[{start_delay_s: 0, time_limit_s: 60, turns: [L, R]}, "
                 "{start_delay_s: 10, time_limit_s: 50, turns: [R, L]}, "
                 "{start_delay_s: 20, time_limit_s: 40}]"]
    for name in [m.strip() for m in args.mines.split(",") if m.strip()]:
        r = mission(_mine(work, name), work / "runs" / f"{name}_{time.time_ns()}", args.duration, overrides)
        print(json.dumps(r), flush=True)
        missions.append(r)
    tot = {k: sum(m[k] for m in missions) for k in (
        "artifacts_seen", "reports_submitted", "score", "budget", "baseline_score", "baseline_reports",
        "no_holding_back_score", "no_holding_back_reports", "ranked_replayed_score")}
    errs = [m["mean_error_m"] for m in missions if m["mean_error_m"] is not None]
    out = {
        "precision": round(tot["score"] / tot["reports_submitted"], 3) if tot["reports_submitted"] else None,
        "score": tot["score"], "artifacts_seen": tot["artifacts_seen"],
        "reports_submitted": tot["reports_submitted"], "budget": tot["budget"],
        "mean_error_m": round(float(np.mean(errs)), 2) if errs else None,
        "baseline_score": tot["baseline_score"], "baseline_reports": tot["baseline_reports"],
        "baseline_precision": round(tot["baseline_score"] / tot["baseline_reports"], 3)
        if tot["baseline_reports"] else None,
        "no_holding_back_score": tot["no_holding_back_score"],
        "no_holding_back_reports": tot["no_holding_back_reports"],
        "replay_equals_live": tot["ranked_replayed_score"] == tot["score"],
        "score_per_seen": round(tot["score"] / tot["artifacts_seen"], 3) if tot["artifacts_seen"] else None,
        "never_above_budget": all(m["reports_submitted"] <= m["budget"] for m in missions),
        "miou": seg["rgb_ir"]["miou"], "miou_rgb_only": seg["rgb"]["miou"],
        "miou_peer": next((seg[v]["miou"] for v in variants
                           if arch[v] == "lraspp" and seg[v]["in_channels"] == 4),
                          None),
        "miou_erfnet": next((seg[v]["miou"] for v in variants
                             if arch[v] == "erfnet" and seg[v]["in_channels"] == 4),
                            None),
        "robot_runs": arch["rgb_ir"],
        "ms_per_frame": {v: seg[v]["ms_per_frame"] for v in variants},
        "iou": {v: seg[v]["iou"] for v in variants},
        "missions": missions, "mission_s": args.duration, "test_frames": len(frames),
    }
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
