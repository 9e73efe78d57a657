"""``applefit run BAG --out DIR``: measure every paired frame of a ROS 2 bag.

Writes, as frames finish (so an interrupted run keeps every finished frame):
``apples.csv`` (thesis columns first), ``images/`` (annotated frames),
``results.mcap`` (applefit_msgs/msg/AppleArray per frame) and ``summary.json``.

``--masks gt`` measures with the ground-truth masks and keypoints of a bag written
by ``applefit synth --bag``: a testing/evaluation mode for the geometry alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from applefit.bag import BagTopics, SyncConfig
from applefit.pipeline.ahead import DETECT_WORKERS
from applefit.pipeline.measure import MODES, MeasureMode
from applefit.pipeline.run import run_bag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d, s = BagTopics(), SyncConfig()
    parser.add_argument("bag", nargs="+",
                        help="ROS 2 bag: a rosbag2 directory or a .mcap/.db3 file; several bags, folders of bags "
                             "or globs run as a batch (one folder per bag and a season table)")
    parser.add_argument("--out", default=None,
                        help="output directory (default: out/run_<bag name>; a batch: out/season)")
    parser.add_argument("--config", default=None, help="parameter YAML (detect:, geometry:, tracker: sections)")
    parser.add_argument("--masks", choices=MODES, default=MeasureMode.MODEL.value,
                        help="model: detection pipeline (default); gt: the ground-truth masks of a synthetic bag "
                             "(testing/evaluation of the geometry alone)")
    parser.add_argument("--color-topic", default=d.color)
    parser.add_argument("--depth-topic", default=d.depth)
    parser.add_argument("--info-topic", default=d.camera_info)
    parser.add_argument("--gt-topic", default=d.ground_truth, help="ground-truth topic of synthetic bags")
    parser.add_argument("--slop-s", type=float, default=s.slop_s, help="largest color/depth stamp difference, s")
    parser.add_argument("--queue-size", type=int, default=s.queue_size, help="messages kept per stream for pairing")
    parser.add_argument("--image-every", type=int, default=1, help="write every Nth annotated image")
    parser.add_argument("--no-images", action="store_true", help="do not write annotated images")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--detect-workers", type=int, default=None,
                        help=f"frames detected at once while the last one is measured (default: {DETECT_WORKERS} for "
                             "one bag, which with one onnxruntime thread per model fill two cores; 1 in each process "
                             "of a batch, whose processes already fill the cores)")


def topics_of(args: argparse.Namespace) -> BagTopics:
    return BagTopics(color=args.color_topic, depth=args.depth_topic, camera_info=args.info_topic,
                     ground_truth=args.gt_topic)


def sync_of(args: argparse.Namespace) -> SyncConfig:
    return SyncConfig(queue_size=args.queue_size, slop_s=args.slop_s)


def run_one(args: argparse.Namespace, bag: str) -> int:
    """One bag, measured in this process (``applefit run BAG``)."""
    out = Path(args.out) if args.out else Path("out") / f"run_{Path(bag).name.split('.')[0]}"
    summary = run_bag(bag, out, mode=args.masks, topics=topics_of(args), sync=sync_of(args), config_path=args.config,
                      images=not args.no_images, image_every=args.image_every, max_frames=args.max_frames,
                      progress=not args.quiet,
                      detect_workers=DETECT_WORKERS if args.detect_workers is None else args.detect_workers)
    print(summary.text())
    return 0
