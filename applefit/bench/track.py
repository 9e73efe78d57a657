"""``applefit bench track``: apple IDs and the apple count against the truth of synthetic tree-row bags.

For each seed a fresh tree-row bag is rendered (:func:`applefit.synth.write_synthetic_bag`,
640x480, 15 fps, the camera moving 0.2 m/s along the row) and measured by
:func:`applefit.pipeline.run_bag`, the chain of ``applefit run``, with the bundled models
(``--masks model``) or the bag's ground-truth masks (``--masks gt``). The tracks are scored
with py-motmetrics (``motmetrics``, dev extra):

- **Truth objects** of a frame: the apples countable there
  (:data:`applefit.pipeline.truth.TRUTH_COUNT_DEFINITION`, per frame). Visible apples below
  that bar are "don't care": a hypothesis matched to one is neither a hit nor a false
  positive.
- **Hypotheses**: the rows of ``apples.csv`` whose ID counts as an apple
  (``apples_unique.csv``), tentative frames included: what a user counts, where it was.
- **Matching**: 3D distance between the recommended center and the true center, at most
  ``--match-m`` (5 cm), Hungarian per frame (motmetrics).

Printed per seed: MOTA, IDF1, ID switches, fragmentations, precision/recall, the count
(apples counted against the truth count) and the per-apple fused diameter MAE against
the per-frame MAE on the same apples (:func:`applefit.results.fusion_errors`); then, pooled
over the seeds, how many meet the issue's targets, how often the fused 1-sigma holds the
truth, and the share of a frame's error its apple's frames share
(:func:`applefit.results.frame_correlation`, what :data:`~applefit.results.FRAME_CORRELATION`
stands for).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from applefit.errors import AppleFitError

#: Default seeds: never used while developing the tracker (that used 201-204).
DEFAULT_SEEDS = (1001, 1002, 1003)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--masks", choices=("model", "gt", "both"), default="model",
                        help="model: bundled detection models (default); gt: ground-truth masks; both")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS),
                        help=f"tree-row seeds, one bag each (default {' '.join(map(str, DEFAULT_SEEDS))})")
    parser.add_argument("--frames", type=int, default=120, help="frames per bag (default 120, 8 s at 15 fps)")
    parser.add_argument("--match-m", type=float, default=0.05, help="largest 3D center distance of a match, m")
    parser.add_argument("--config", default=None, help="parameter YAML (tracker:, detect:, geometry:)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--keep", type=Path, default=None, help="keep bags and runs in this directory")


def _truth_frames(bag: Path) -> list[tuple[int, dict[int, np.ndarray], set[int]]]:
    """Per frame of the bag: its stamp, center of every visible true apple, and the countable ones."""
    from applefit.bag import BagReader
    from applefit.pipeline.truth import countable_truth

    out = []
    for f in BagReader(bag).frames():
        gt = f.ground_truth
        if gt is None:
            raise AppleFitError(f"{bag} has no ground truth")
        visible = {int(a.apple_id): np.asarray(a.center, float) for a in gt.apples
                   if a.mask_crop is not None and a.mask_crop.any()}
        out.append((int(f.stamp_ns), visible, set(countable_truth(gt))))
    return out


def score_run(run_dir: Path, truth: list[tuple[int, dict[int, np.ndarray], set[int]]], *,
              match_m: float = 0.05) -> dict[str, Any]:
    """MOT figures (py-motmetrics), the count and the fusion errors of one ``applefit run`` output."""
    import motmetrics as mm

    from applefit.pipeline.truth import TRUTH_MIN_FRAMES
    from applefit.results import fusion_errors, read_apples_csv, read_unique_csv

    table = read_apples_csv(run_dir / "apples.csv")
    unique = read_unique_csv(run_dir / "apples_unique.csv")
    counted = set(unique["ID"].tolist())
    acc = mm.MOTAccumulator(auto_id=True)
    frames_seen: dict[int, int] = {}
    for index, (_, visible, countable) in enumerate(truth):
        for g in countable:
            frames_seen[g] = frames_seen.get(g, 0) + 1
        rows = table.select((table["frame"] == index) & np.isin(table["ID"], list(counted)))
        hyp_ids = rows["ID"].tolist()
        hyp = np.stack([rows["X_m"], rows["Y_m"], rows["Z_m"]], axis=1) if len(rows) else np.zeros((0, 3))
        vis_ids = list(visible)
        vis = np.stack([visible[g] for g in vis_ids]) if vis_ids else np.zeros((0, 3))
        # Hypotheses on a visible apple below the countable bar are neither hits nor false positives.
        drop: set[int] = set()
        if len(hyp) and len(vis):
            d = np.linalg.norm(hyp[:, None, :] - vis[None, :, :], axis=2)
            d = np.where(np.isfinite(d), d, 1e3)
            r, c = linear_sum_assignment(d)
            drop = {int(i) for i, j in zip(r, c, strict=True) if d[i, j] <= match_m and vis_ids[j] not in countable}
        keep = [i for i in range(len(hyp_ids)) if i not in drop]
        obj_ids = sorted(countable)
        objs = np.stack([visible[g] for g in obj_ids]) if obj_ids else np.zeros((0, 3))
        hyps = hyp[keep]
        dist = mm.distances.norm2squared_matrix(objs, hyps, max_d2=match_m ** 2) if len(objs) and len(hyps) \
            else np.zeros((len(objs), len(hyps)))
        acc.update(obj_ids, [hyp_ids[i] for i in keep], dist)
    names = ["mota", "idf1", "num_switches", "num_fragmentations", "precision", "recall", "num_false_positives",
             "num_misses", "num_unique_objects"]
    metrics = mm.metrics.create().compute(acc, metrics=names, name="run")
    m = {k: float(metrics[k].iloc[0]) for k in names}
    truth_count = sum(1 for n in frames_seen.values() if n >= TRUTH_MIN_FRAMES)
    fused = fusion_errors(table, [dict(zip(unique, vals, strict=True))
                                  for vals in zip(*(unique[k].tolist() for k in unique), strict=True)])
    return {"mota": m["mota"], "idf1": m["idf1"], "id_switches": int(m["num_switches"]),
            "fragmentations": int(m["num_fragmentations"]), "precision": m["precision"], "recall": m["recall"],
            "false_positives": int(m["num_false_positives"]), "misses": int(m["num_misses"]),
            "apples_counted": len(counted), "truth_count": truth_count,
            "count_error": (len(counted) - truth_count) / truth_count if truth_count else float("nan"),
            "apple_ids_all": int(np.unique(table["ID"]).size), **{f"fused_{k}": v for k, v in fused.items()}}


def bench_seed(seed: int, *, frames: int, modes: list[str], work: Path, match_m: float,
               config: str | None) -> dict[str, dict[str, Any]]:
    from applefit.pipeline import run_bag
    from applefit.synth.bag import write_synthetic_bag

    bag = work / f"treerow_{seed}_{frames}.mcap"
    if not bag.exists():
        print(f"bench track: rendering a {frames}-frame tree-row bag, seed {seed}", file=sys.stderr)
        write_synthetic_bag(bag, frames=frames, renderer="treerow", seed=seed)
    truth = _truth_frames(bag)
    out = {}
    for mode in modes:
        run_dir = work / f"run_{seed}_{mode}"
        t0 = time.perf_counter()
        run_bag(bag, run_dir, mode=mode, config_path=config, images=False, results_bag=False, progress=False)
        out[mode] = r = score_run(run_dir, truth, match_m=match_m)
        print(f"bench track: seed {seed} ({mode} masks) in {time.perf_counter() - t0:.0f} s: IDF1 {r['idf1']:.3f}, "
              f"{r['apples_counted']} apples counted, {r['truth_count']} true", file=sys.stderr)
    return out


def pooled(results: dict[str, dict[str, dict[str, Any]]], mode: str) -> dict[str, Any]:
    """Over the seeds of one mask source: how many meet the targets, and the fusion ratio over all their apples.

    ``fused_ratio`` pools the apples of every seed (sum of fused errors / sum of per-frame
    errors), so a seed with more apples weighs more, as the per-seed ratio weighs its apples;
    ``fused_within_1sigma`` likewise.
    """
    rows = [by_mode[mode] for by_mode in results.values() if mode in by_mode]
    n = sum(int(r["fused_n_apples"]) for r in rows)
    fused = sum(r["fused_fused_mae_mm"] * r["fused_n_apples"] for r in rows if r["fused_n_apples"])
    frame = sum(r["fused_frame_mae_mm"] * r["fused_n_apples"] for r in rows if r["fused_n_apples"])
    within = sum(r.get("fused_within_1sigma", float("nan")) * r["fused_n_apples"] for r in rows if r["fused_n_apples"])
    return {"seeds": len(rows), "idf1_at_least_0.95": sum(r["idf1"] >= 0.95 for r in rows),
            "count_within_5_percent": sum(abs(r["count_error"]) <= 0.05 + 1e-9 for r in rows),  # 21 of 20 is 5 %
            "idf1_min": min((r["idf1"] for r in rows), default=float("nan")),
            "fused_n_apples": n, "fused_ratio": fused / frame if frame > 0 else float("nan"),
            "fused_within_1sigma": within / n if n else float("nan")}


def _line(seed: int | str, mode: str, r: dict[str, Any]) -> str:
    return (f"{seed!s:>6} {mode:>5} {r['mota']:6.3f} {r['idf1']:6.3f} {r['id_switches']:4d} {r['fragmentations']:5d} "
            f"{r['precision']:6.3f} {r['recall']:6.3f} {r['apples_counted']:4d}/{r['truth_count']:<4d} "
            f"{100 * r['count_error']:+6.1f} % {r['fused_fused_mae_mm']:6.2f} {r['fused_frame_mae_mm']:6.2f} "
            f"{r['fused_ratio']:5.2f}")


def run(args: argparse.Namespace) -> int:
    from applefit.pipeline.truth import TRUTH_COUNT_DEFINITION
    from applefit.results import FRAME_CORRELATION, frame_correlation, read_apples_csv

    modes = ["model", "gt"] if args.masks == "both" else [args.masks]
    results: dict[str, Any] = {"frames": args.frames, "match_m": args.match_m, "truth_count": TRUTH_COUNT_DEFINITION,
                               "seeds": {}}
    with tempfile.TemporaryDirectory(prefix="applefit_bench_track_") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            results["seeds"][str(seed)] = bench_seed(seed, frames=args.frames, modes=modes, work=work,
                                                     match_m=args.match_m, config=args.config)
        # How much of a frame's error the frames of one apple share (results.FRAME_CORRELATION).
        shared = {mode: frame_correlation([read_apples_csv(work / f"run_{seed}_{mode}" / "apples.csv")
                                           for seed in args.seeds]) for mode in modes}
    print(f"tree-row bags, {args.frames} frames, 3D match <= {100 * args.match_m:g} cm; truth count: "
          f"{TRUTH_COUNT_DEFINITION}")
    print("  seed masks   MOTA   IDF1  IDsw frags   prec    rec  counted/truth  error  fusedMAE frameMAE ratio (mm)")
    for seed, by_mode in results["seeds"].items():
        for mode, r in by_mode.items():
            print(_line(seed, mode, r))
    results["pooled"] = {mode: {**pooled(results["seeds"], mode), "frame_correlation": shared[mode][0],
                                "frame_correlation_apples": shared[mode][1]} for mode in modes}
    for mode, p in results["pooled"].items():
        print(f"{mode} masks, {p['seeds']} seeds: IDF1 >= 0.95 on {p['idf1_at_least_0.95']} (lowest "
              f"{p['idf1_min']:.3f}), count within 5 % on {p['count_within_5_percent']}; fused / per-frame diameter "
              f"MAE over all {p['fused_n_apples']} apples {p['fused_ratio']:.3f}, their fused 1-sigma holds the truth "
              f"for {100 * p['fused_within_1sigma']:.0f} % (68 % if honest); the frames of one apple share "
              f"{p['frame_correlation']:.2f} of their error variance ({p['frame_correlation_apples']} apples; "
              f"results.FRAME_CORRELATION is {FRAME_CORRELATION})")
    print(json.dumps(results, indent=2, default=float))
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2, default=float) + "\n")
    return 0
