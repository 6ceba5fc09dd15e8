"""Open-cell detection with an ONNX object detector (YOLOv5 or YOLOv8 export) via onnxruntime.

§4.3.1: two classes, *fully visible* and *partially occluded* open cells; only fully visible
ones are used for mapping; class-agnostic NMS at IoU 0.3 (§5.1).  A cell's centre is its
box centre and its radius half the mean of the box's width and height (the paper says "the
average of the bounding box's vertical and horizontal sizes", a diameter).

Output layouts: YOLOv5 ``(1, N, 5 + nc)`` rows ``cx, cy, w, h, objectness, class scores``
(score = objectness x class score); YOLOv8 ``(1, 4 + nc, N)`` columns ``cx, cy, w, h, class
scores``.  ``format="auto"`` decides from the model's metadata only: a ``beefilter_format``
entry; Ultralytics' ``version``/``task`` entries (YOLOv8 heads); the YOLOv5 repository's
``stride`` + ``names`` without them (YOLOv5).  With no such metadata it refuses: an
``(1, N, 6)`` output may be a one-class YOLOv5 head or an NMS-included export
(``x1, y1, x2, y2, score, class``), and guessing would silently produce wrong boxes.
"""
from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import cv2
import numpy as np

from .hough import FULLY_VISIBLE, PARTIALLY_OCCLUDED, Detections

FORMATS = ("yolov5", "yolov8")


@dataclasses.dataclass(frozen=True)
class Letterbox:
    """The resize-and-pad that maps an image into the network input, and back.

    ``input = original * scale + (left, top)``.
    """

    scale: float
    left: int
    top: int


def letterbox(image: np.ndarray, size: tuple[int, int], fill: int = 114) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping the aspect ratio and pad to ``size`` = (width, height), as Ultralytics does."""
    h, w = image.shape[:2]
    scale = min(size[0] / w, size[1] / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    left, top = int(round((size[0] - nw) / 2 - 0.1)), int(round((size[1] - nh) / 2 - 0.1))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) else image
    out = cv2.copyMakeBorder(resized, top, size[1] - nh - top, left, size[0] - nw - left, cv2.BORDER_CONSTANT,
                             value=(fill, fill, fill))
    return out, Letterbox(scale, left, top)


def unletterbox(xywh: np.ndarray, box: Letterbox) -> np.ndarray:
    """``(K, 4)`` centre-size boxes from network-input pixels back to original-image pixels."""
    out = np.asarray(xywh, float).copy()
    out[:, 0] = (out[:, 0] - box.left) / box.scale
    out[:, 1] = (out[:, 1] - box.top) / box.scale
    out[:, 2:4] /= box.scale
    return out


def box_iou(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """IoU of one ``(4,)`` xyxy box with ``(K, 4)`` boxes."""
    x1, y1 = np.maximum(box[0], others[:, 0]), np.maximum(box[1], others[:, 1])
    x2, y2 = np.minimum(box[2], others[:, 2]), np.minimum(box[3], others[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
    return inter / np.maximum(area(box) + area(others) - inter, 1e-12)


def nms(xyxy: np.ndarray, score: np.ndarray, iou: float = 0.3) -> np.ndarray:
    """Greedy class-agnostic NMS; indices kept, best score first."""
    order = np.argsort(-score, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        order = order[1:][box_iou(xyxy[i], xyxy[order[1:]]) <= iou]
    return np.asarray(keep, np.int64)


def decode(output: np.ndarray, fmt: str, num_classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw head output -> ``(K, 4)`` cx-cy-w-h boxes, ``(K,)`` scores, ``(K,)`` class ids."""
    out = np.asarray(output, np.float32)
    if out.ndim == 3 and out.shape[0] == 1:
        out = out[0]
    if fmt == "yolov5":
        if out.ndim != 2 or out.shape[1] != 5 + num_classes:
            raise ValueError(f"YOLOv5 output must be (1, N, {5 + num_classes}), got {output.shape}")
        cls = out[:, 5:]
        best = cls.argmax(1)
        return out[:, :4], out[:, 4] * cls[np.arange(len(out)), best], best
    if fmt == "yolov8":
        if out.ndim != 2 or out.shape[0] != 4 + num_classes:
            raise ValueError(f"YOLOv8 output must be (1, {4 + num_classes}, N), got {output.shape}")
        out = out.T
        cls = out[:, 4:]
        best = cls.argmax(1)
        return out[:, :4], cls[np.arange(len(out)), best], best
    raise ValueError(f"unknown detector format {fmt!r}, expected one of {FORMATS}")


def format_from_metadata(meta: dict[str, str], source: str) -> str:
    """The output layout named by an export's metadata (see the module docstring)."""
    if meta.get("beefilter_format") in FORMATS:
        return meta["beefilter_format"]
    if "version" in meta or "task" in meta:
        return "yolov8"
    if "stride" in meta and "names" in meta:
        return "yolov5"
    raise ValueError(f"{source}: the model's metadata does not say whether its output is YOLOv5 (1, N, 5+nc), "
                     "YOLOv8 (1, 4+nc, N) or an NMS-included export; pass the format explicitly "
                     "(--detector-format yolov5|yolov8)")


def class_names(meta: dict[str, str]) -> list[str]:
    """Class names from an export's ``names`` entry, default (fully visible, partially occluded)."""
    if "names" not in meta:
        return [FULLY_VISIBLE, PARTIALLY_OCCLUDED]
    names = ast.literal_eval(meta["names"])
    if isinstance(names, dict):
        return [str(names[k]) for k in sorted(names)]
    return [str(n) for n in names]


class OnnxDetector:
    """An ONNX cell detector: ``detect(image) -> Detections`` in original-image pixels.

    Args:
        model: path of the ``.onnx`` file.
        fmt: ``"yolov5"``, ``"yolov8"`` or ``"auto"`` (from metadata, never from shapes).
        score_threshold: minimum box score (0.5, as the paper's P/R/F1 evaluation).
        iou: class-agnostic NMS threshold (0.3, §5.1).
        names: class names in output order (default: from metadata, else
            ``fully_visible``, ``partially_occluded``); the first is the one used for mapping
            unless ``mapping_class`` says otherwise.
    """

    def __init__(self, model: str | Path, fmt: str = "auto", score_threshold: float = 0.5, iou: float = 0.3,
                 names: list[str] | None = None, mapping_class: str = FULLY_VISIBLE):
        import onnxruntime as ort

        self.source = str(model)
        try:
            self.session = ort.InferenceSession(self.source, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise ValueError(f"{self.source}: not a readable ONNX model ({e})") from e
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.format = format_from_metadata(meta, self.source) if fmt == "auto" else fmt
        if self.format not in FORMATS:
            raise ValueError(f"{self.source}: unknown detector format {fmt!r}, expected auto, yolov5 or yolov8")
        self.names = names or class_names(meta)
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        h, w = inp.shape[2], inp.shape[3]
        if not (isinstance(h, int) and isinstance(w, int)):
            imgsz = ast.literal_eval(meta.get("imgsz", "[640, 640]"))
            h, w = (imgsz, imgsz) if isinstance(imgsz, int) else imgsz
        self.input_size = (int(w), int(h))
        self.score_threshold, self.iou = score_threshold, iou
        self.mapping_class = mapping_class

    def raw(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """The network's output for a BGR or grey image, and the letterbox used."""
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        boxed, box = letterbox(image, self.input_size)
        x = boxed[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        return self.session.run(None, {self.input_name: np.ascontiguousarray(x)})[0], box

    def detect(self, image: np.ndarray, mapping_only: bool = False) -> Detections:
        """Cells in ``image``: score threshold, class-agnostic NMS, back to image pixels.

        Args:
            mapping_only: keep only the mapping class (fully visible cells, §4.3.1).
        """
        out, box = self.raw(image)
        xywh, score, cls = decode(out, self.format, len(self.names))
        ok = score >= self.score_threshold
        xywh, score, cls = unletterbox(xywh[ok], box), score[ok], cls[ok]
        xyxy = np.concatenate([xywh[:, :2] - xywh[:, 2:] / 2, xywh[:, :2] + xywh[:, 2:] / 2], 1)
        keep = nms(xyxy, score, self.iou)
        xywh, score, labels = xywh[keep], score[keep], np.asarray(self.names, dtype=object)[cls[keep]]
        if mapping_only:
            m = labels == self.mapping_class
            xywh, score, labels = xywh[m], score[m], labels[m]
        return Detections(xywh[:, 0], xywh[:, 1], (xywh[:, 2] + xywh[:, 3]) / 4, score.astype(float), labels)
