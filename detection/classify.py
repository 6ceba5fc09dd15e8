"""Cell crops and ONNX binary classifiers: the image side of sensors B, C and E (§4.4.2-4.4.4).

A crop is a square around a cell's pixel position, ``crop_cells`` cell diameters wide,
resized to the classifier's input (128 x 128 in the paper); crops reaching past the image
edge are padded by replicating the border.  The classifier's output is read as the score of
its positive class (open brood for B, capped brood for C, egg laying for E):
``activation="probability"`` takes a ``(1, 1)`` output or column 1 of ``(1, 2)`` as is and
refuses values outside [0, 1]; ``"sigmoid"`` and ``"softmax"`` turn logits into it.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ACTIVATIONS = ("probability", "sigmoid", "softmax")


def crop(image: np.ndarray, centre: np.ndarray, side: float, size: int) -> np.ndarray:
    """A ``size x size`` crop of side ``side`` px centred on ``centre`` = (x, y) px."""
    half = side / 2
    m = np.array([[size / side, 0, -(centre[0] - half) * size / side],
                  [0, size / side, -(centre[1] - half) * size / side]])
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def upright(image: np.ndarray, heading_deg: float) -> np.ndarray:
    """Rotate about the centre so that a queen facing ``heading_deg`` (counter-clockwise from
    image-up) faces up (§4.4.4)."""
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), -heading_deg, 1.0)  # OpenCV: positive = counter-clockwise
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


class OnnxClassifier:
    """A binary image classifier: ``scores(crops) -> (K,)`` positive-class probabilities."""

    def __init__(self, model: str | Path, activation: str = "probability"):
        import onnxruntime as ort

        if activation not in ACTIVATIONS:
            raise ValueError(f"activation {activation!r}, expected one of {ACTIVATIONS}")
        self.source, self.activation = str(model), activation
        try:
            self.session = ort.InferenceSession(self.source, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise ValueError(f"{self.source}: not a readable ONNX model ({e})") from e
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.batch = inp.shape[0] if isinstance(inp.shape[0], int) else None
        h, w = inp.shape[2], inp.shape[3]
        self.size = int(h) if isinstance(h, int) else 128
        if isinstance(w, int) and w != self.size:
            raise ValueError(f"{self.source}: classifier input must be square, got {inp.shape}")

    def scores(self, crops: np.ndarray) -> np.ndarray:
        """``(K, S, S, 3)`` uint8 BGR crops (or ``(K, S, S)`` grey) -> ``(K,)`` float32 scores."""
        crops = np.asarray(crops)
        if not len(crops):
            return np.zeros(0, np.float32)
        if crops.ndim == 3:
            crops = np.repeat(crops[..., None], 3, axis=3)
        x = np.ascontiguousarray(crops[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32) / 255.0
        step = self.batch or len(x)
        out = np.concatenate([self.session.run(None, {self.input_name: x[i:i + step]})[0].reshape(len(x[i:i + step]), -1)
                              for i in range(0, len(x), step)])
        if out.shape[1] not in (1, 2):
            raise ValueError(f"{self.source}: a binary classifier outputs 1 or 2 values per image, got {out.shape[1]}")
        if self.activation == "softmax":
            if out.shape[1] != 2:
                raise ValueError(f"{self.source}: softmax needs two outputs per image")
            e = np.exp(out - out.max(1, keepdims=True))
            p = e[:, 1] / e.sum(1)
        elif self.activation == "sigmoid":
            p = 1.0 / (1.0 + np.exp(-out[:, -1]))
        else:
            p = out[:, -1]
            if not np.all((p >= 0) & (p <= 1)):
                raise ValueError(f"{self.source}: outputs outside [0, 1]; pass activation 'sigmoid' or 'softmax'")
        return p.astype(np.float32)
