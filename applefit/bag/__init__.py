"""ROS 2 bags without ROS (rosbags): read RGB-D frames, pair them, write results and synthetic bags.

- :class:`BagReader` yields :class:`BagFrame` (color + aligned depth + intrinsics [+ ground truth]).
- :class:`ApproximateTimeSync` pairs streams by stamp (shared with the live node).
- :func:`write_synthetic_bag` writes a bag with exact ground truth (``applefit synth --bag``).
- :func:`run_bag` is ``applefit run``: CSV, annotated images and ``results.mcap``.
"""

from applefit.bag.decode import UnsupportedEncoding, decode_color, decode_depth, stamp_ns
from applefit.bag.groundtruth import GROUND_TRUTH_TOPIC, GroundTruthFrame, TruthApple, decode_ground_truth
from applefit.bag.measure import GroundTruthMeasure, Measure, Measurement, PipelineMeasure, make_measure
from applefit.bag.reader import BagFrame, BagReader, BagTopics, FrameBuilder, ReadStats, iter_messages
from applefit.bag.results import FrameProcessor, FrameResult, apple_array_msg
from applefit.bag.sync import ApproximateTimeSync, SyncConfig
from applefit.bag.synthbag import SyntheticBagInfo, write_synthetic_bag
from applefit.bag.types import typestore
from applefit.bag.writer import BagWriter

__all__ = [
    "GROUND_TRUTH_TOPIC",
    "ApproximateTimeSync",
    "BagFrame",
    "BagReader",
    "BagTopics",
    "BagWriter",
    "FrameBuilder",
    "FrameProcessor",
    "FrameResult",
    "GroundTruthFrame",
    "GroundTruthMeasure",
    "Measure",
    "Measurement",
    "PipelineMeasure",
    "ReadStats",
    "SyncConfig",
    "SyntheticBagInfo",
    "TruthApple",
    "UnsupportedEncoding",
    "apple_array_msg",
    "decode_color",
    "decode_depth",
    "decode_ground_truth",
    "iter_messages",
    "make_measure",
    "stamp_ns",
    "typestore",
    "write_synthetic_bag",
]


def run_bag(*args, **kwargs):  # noqa: ANN002, ANN003 - thin lazy re-export (cli imports viz/cv2)
    """See :func:`applefit.bag.cli.run_bag`."""
    from applefit.bag.cli import run_bag as _run

    return _run(*args, **kwargs)
