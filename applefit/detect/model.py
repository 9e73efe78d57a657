"""ONNX Runtime wrappers of ultralytics-exported YOLO segmentation and pose models.

A model is loaded once (an ``onnxruntime.InferenceSession``) and then called per frame.
Ultralytics writes its settings into the ONNX metadata (``task``, ``names``, ``imgsz``,
``stride``, ``kpt_shape``, ``end2end``, ...; ultralytics/engine/exporter.py): they are
used to refuse a model of the wrong task and to size the input. Both YOLOv8 and YOLO11
exports share the output layout (see :mod:`applefit.detect.decode`).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from applefit.detect.decode import MIRROR_MERGES, Detections, decode_pose, decode_segment, decode_segment_mirrored
from applefit.detect.preprocess import CHANNEL_ORDERS, LETTERBOX_MODES, Letterbox, check_image, to_input_tensor
from applefit.errors import InputError, ModelError

TASKS = ("segment", "pose")


@dataclass(frozen=True, slots=True)
class ModelInfo:
    """What applefit knows about a loaded model (from its ONNX metadata and graph)."""

    path: Path
    task: str
    names: dict[int, str]
    imgsz: tuple[int, int]  # (H, W) used for the input
    stride: int
    dynamic: bool  # input height/width are symbolic
    end2end: bool
    kpt_shape: tuple[int, int] | None  # (keypoints, values per keypoint) of pose models
    input_dtype: type[np.floating[Any]]  # float32, or float16 for half-precision exports
    metadata: dict[str, str]


def _literal(value: str | None, default: Any = None) -> Any:
    if value is None:
        return default
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value


class YoloModel:
    """An ultralytics YOLO model exported to ONNX, run with onnxruntime on the CPU.

    ``task`` ("segment" or "pose") is checked against the model's metadata. ``imgsz``
    overrides the input size of a model exported with ``dynamic=True`` (a multiple of the
    stride); fixed-size models always run at their exported size. ``threads`` sets the
    intra-op thread count (0: onnxruntime's default, one per core).

    ``letterbox`` shapes the input of a dynamic-shape model: "auto" (default) the smallest
    stride-aligned rectangle around the image resized to ``imgsz``, as ultralytics' ``predict``
    does (``rect=True``); "square" the full ``imgsz`` square. A fixed-size model always gets
    the square it was exported with. Note that ultralytics' ``predict`` on a dynamic ONNX file
    uses its own default ``imgsz=640`` unless told otherwise, where this class uses the size in
    the model's metadata (the export size); pass ``imgsz`` to match.
    """

    def __init__(self, path: str | Path, *, task: str, imgsz: int | tuple[int, int] | None = None,
                 threads: int = 0, kpt_shape: tuple[int, int] | None = None,
                 providers: list[str] | None = None, letterbox: str = "auto") -> None:
        if task not in TASKS:
            raise InputError(f"task must be one of {TASKS}, got {task!r}")
        if letterbox not in LETTERBOX_MODES:
            raise InputError(f"letterbox must be one of {LETTERBOX_MODES}, got {letterbox!r}")
        self.letterbox_mode = letterbox
        self.session = _open_session(Path(path), threads=threads, providers=providers)
        self.info = _model_info(Path(path), self.session, task=task, imgsz=imgsz, kpt_shape=kpt_shape)
        self._input_name = self.session.get_inputs()[0].name
        self._output_names = [o.name for o in self.session.get_outputs()]

    @property
    def task(self) -> str:
        return self.info.task

    def __repr__(self) -> str:
        i = self.info
        return f"YoloModel({str(i.path)!r}, task={i.task!r}, imgsz={i.imgsz}, names={i.names})"

    def letterbox(self, image_shape: tuple[int, int], *, rect: bool | None = None) -> Letterbox:
        """Letterbox geometry for an image of ``image_shape`` (h, w).

        ``rect``: minimum rectangle (True) or square (False); None = this model's ``letterbox``
        mode. Fixed-size models always get their square.
        """
        auto = self.letterbox_mode == "auto" if rect is None else rect
        return Letterbox.compute(image_shape, self.info.imgsz, stride=self.info.stride, auto=auto and self.info.dynamic)

    def raw(self, image: np.ndarray, *, channels: str = "rgb", rect: bool | None = None,
            mirrored: bool = False) -> tuple[list[np.ndarray], Letterbox]:
        """Run the network; returns the raw outputs and the letterbox used (``rect``: see :meth:`letterbox`).

        ``mirrored``: the outputs are twice as many, those of the input tensor and then those of
        its left-right mirror image (see :meth:`decode`).
        """
        check_image(image)
        lb = self.letterbox(image.shape[:2], rect=rect)
        x = to_input_tensor(image, lb, channels=channels, dtype=self.info.input_dtype)
        outputs = self.session.run(self._output_names, {self._input_name: x})
        if mirrored:
            outputs += self.session.run(self._output_names, {self._input_name: np.ascontiguousarray(x[..., ::-1])})
        return [np.asarray(o, dtype=np.float32) for o in outputs], lb

    def decode(self, outputs: list[np.ndarray], lb: Letterbox, *, conf: float = 0.25, iou: float = 0.7,
               max_det: int = 300, retina_masks: bool = False, mirrored: str = "off") -> Detections:
        """Post-process raw outputs (see :mod:`applefit.detect.decode`; ``retina_masks``: segment models).

        ``mirrored`` one of :data:`~applefit.detect.decode.MIRROR_MERGES` (segment models): ``outputs``
        are those of :meth:`raw` with ``mirrored``, and the two views are merged so
        (:func:`applefit.detect.decode.decode_segment_mirrored`); "off": one view.
        """
        _check_thresholds(conf, iou)
        nc = len(self.info.names)
        _check_mirrored(mirrored, self.info.task)
        if mirrored != "off":
            half = len(outputs) // 2
            return decode_segment_mirrored(outputs[:half], outputs[half:], lb, nc=nc, conf=conf, iou=iou,
                                           max_det=max_det, end2end=self.info.end2end, retina_masks=retina_masks,
                                           merge=mirrored)
        if self.info.task == "segment":
            return decode_segment(outputs, lb, nc=nc, conf=conf, iou=iou, max_det=max_det, end2end=self.info.end2end,
                                  retina_masks=retina_masks)
        assert self.info.kpt_shape is not None
        return decode_pose(outputs, lb, nc=nc, kpt_shape=self.info.kpt_shape, conf=conf, iou=iou, max_det=max_det,
                           end2end=self.info.end2end)

    def predict(self, image: np.ndarray, *, channels: str = "rgb", conf: float = 0.25, iou: float = 0.7,
                max_det: int = 300, rect: bool | None = None, retina_masks: bool = False,
                mirrored: str = "off") -> Detections:
        """Detections in ``image`` (H, W, 3) uint8; ``channels`` is its order, "rgb" or "bgr".

        ``rect``: minimum-rectangle (True) or square (False) input for a dynamic-shape model;
        None = the model's ``letterbox`` mode ("auto" unless set otherwise). ``retina_masks``
        (segment models): masks resampled from the prototypes straight to the image's pixels,
        as ultralytics' option of that name (:func:`applefit.detect.decode.decode_masks`).
        ``mirrored`` one of :data:`~applefit.detect.decode.MIRROR_MERGES` (segment models): the
        network also runs on the left-right mirror image and the two views' detections are merged
        so (test-time augmentation; twice the network's cost;
        :func:`~applefit.detect.decode.decode_segment_mirrored`).
        The defaults give ultralytics' ``predict`` results.
        """
        if channels not in CHANNEL_ORDERS:
            raise InputError(f"channels must be one of {CHANNEL_ORDERS}, got {channels!r}")
        _check_mirrored(mirrored, self.info.task)
        outputs, lb = self.raw(image, channels=channels, rect=rect, mirrored=mirrored != "off")
        return self.decode(outputs, lb, conf=conf, iou=iou, max_det=max_det, retina_masks=retina_masks,
                           mirrored=mirrored)


#: ``mirrored`` of :meth:`YoloModel.predict`: one view, or two merged as :data:`MIRROR_MERGES` says.
MIRROR_MODES = ("off", *MIRROR_MERGES)


def _check_mirrored(mirrored: str, task: str) -> None:
    if mirrored not in MIRROR_MODES:
        raise InputError(f"mirrored must be one of {MIRROR_MODES}, got {mirrored!r}")
    if mirrored != "off" and task != "segment":
        raise InputError(f"mirrored (left-right test-time augmentation) is for segment models, not {task!r} ones")


def _check_thresholds(conf: float, iou: float) -> None:
    if not 0.0 <= conf <= 1.0:
        raise InputError(f"conf must be in [0, 1], got {conf}")
    if not 0.0 <= iou <= 1.0:
        raise InputError(f"iou must be in [0, 1], got {iou}")


def _open_session(path: Path, *, threads: int, providers: list[str] | None) -> Any:
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(f"model file not found: {path}")
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        opts.intra_op_num_threads = int(threads)
    opts.log_severity_level = 3  # errors only; ORT warns about unused initialisers of ultralytics graphs
    # No busy-waiting of idle worker threads: the pipeline alternates two sessions on a few shared
    # cores, and one session's spinning threads would steal them from the other
    # (`applefit bench detect` shows the difference on the machine at hand).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=providers or ["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own pybind types (InvalidProtobuf, Fail, ...)
        raise ModelError(f"cannot load ONNX model {path}: {type(exc).__name__}: {exc}") from None


def _model_info(path: Path, session: Any, *, task: str, imgsz: int | tuple[int, int] | None,
                kpt_shape: tuple[int, int] | None) -> ModelInfo:
    meta = dict(session.get_modelmeta().custom_metadata_map)
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4:
        raise ModelError(f"{path}: expected one (1, 3, H, W) image input, got {[(i.name, i.shape) for i in inputs]}")
    n4 = sum(len(o.shape) == 4 for o in outputs)
    model_task = meta.get("task") or ("segment" if n4 == 1 and len(outputs) == 2 else None)
    if model_task is None:
        raise ModelError(f"{path} has no ultralytics 'task' metadata; export it with ultralytics "
                         "('yolo export model=best.pt format=onnx')")
    if model_task != task:
        raise ModelError(f"{path} is a '{model_task}' model, but a '{task}' model is needed here")
    if task == "segment" and (len(outputs) != 2 or n4 != 1):
        raise ModelError(f"{path}: a segment model has two outputs (detections, prototypes), got "
                         f"{[(o.name, o.shape) for o in outputs]}")
    names = _literal(meta.get("names"), {0: "object"})
    if isinstance(names, list):
        names = dict(enumerate(names))
    stride = int(_literal(meta.get("stride"), 32))
    end2end = bool(_literal(meta.get("end2end"), False))
    h, w = inputs[0].shape[2:]
    dynamic = not (isinstance(h, int) and isinstance(w, int))
    size: tuple[int, int]
    if dynamic:
        size = _input_size(imgsz if imgsz is not None else _literal(meta.get("imgsz"), 640))
        if size[0] % stride or size[1] % stride:
            raise InputError(f"imgsz {size} must be a multiple of the model stride {stride}")
    else:
        size = (int(h), int(w))
    kshape: tuple[int, int] | None = None
    if task == "pose":
        given: Any = tuple(kpt_shape) if kpt_shape is not None else _literal(meta.get("kpt_shape"))
        if not given or len(given) != 2:
            raise ModelError(f"{path}: pose model without 'kpt_shape' metadata; pass kpt_shape=(K, 2 or 3)")
        kshape = (int(given[0]), int(given[1]))
    _check_channels(path, outputs, task=task, nc=len(names), kpt_shape=kshape, end2end=end2end)
    dtype = np.float16 if "float16" in inputs[0].type else np.float32
    return ModelInfo(path=path, task=task, names={int(k): str(v) for k, v in names.items()}, imgsz=size,
                     stride=stride, dynamic=dynamic, end2end=end2end, kpt_shape=kshape, input_dtype=dtype,
                     metadata=meta)


def _input_size(value: Any) -> tuple[int, int]:
    """(H, W) input size from an ``imgsz`` value: one size for a square input, or an (H, W) pair."""
    square = np.isscalar(value)  # as a plain bool: mypy would otherwise narrow ``value`` to numpy's scalar union
    if square:
        return int(value), int(value)
    hw = [int(s) for s in value]
    if len(hw) != 2:
        raise InputError(f"imgsz must be one size or (H, W), got {value!r}")
    return hw[0], hw[1]


def _check_channels(path: Path, outputs: list[Any], *, task: str, nc: int, kpt_shape: tuple[int, int] | None,
                    end2end: bool) -> None:
    """The detection output must have the width the metadata implies, else decoding would be garbage."""
    det = next(o for o in outputs if len(o.shape) == 3)
    width = det.shape[2] if end2end else det.shape[1]
    if not isinstance(width, int):
        return
    if task == "pose":
        assert kpt_shape is not None
        expected = (6 if end2end else 4 + nc) + kpt_shape[0] * kpt_shape[1]
    else:
        proto = next(o for o in outputs if len(o.shape) == 4)
        nm = proto.shape[1]
        if not isinstance(nm, int):
            return
        expected = (6 if end2end else 4 + nc) + nm
    if width != expected:
        raise ModelError(f"{path}: detection output has {width} values per candidate, expected {expected} for a "
                         f"{task} model with {nc} classes" + (f" and kpt_shape {kpt_shape}" if kpt_shape else ""))
