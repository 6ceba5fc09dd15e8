"""The ONNX detector's decoding, letterbox inverse, NMS and format choice, on tiny graphs."""
import numpy as np
import pytest

from detection.onnx_detector import OnnxDetector, decode, letterbox, nms, unletterbox
from onnx_graphs import constant_head

IMAGE = np.zeros((1080, 1920, 3), np.uint8)  # letterboxed into 640 x 640: scale 1/3, 140 px top pad
# boxes in original pixels: (cx, cy, w, h), objectness, class scores (fully visible, occluded)
BOXES = np.array([
    [300, 200, 120, 126, 0.9, 0.95, 0.05],   # kept, fully visible
    [306, 204, 120, 120, 0.8, 0.90, 0.10],   # overlaps the first (IoU > 0.3): suppressed
    [900, 600, 114, 120, 0.9, 0.20, 0.80],   # kept, partially occluded
    [1500, 900, 120, 120, 0.3, 0.90, 0.10],  # score 0.27 < 0.5: dropped
])


def to_input(boxes):
    b = boxes.copy()
    b[:, :4] /= 3.0
    b[:, 1] += 140
    return b


def v5_output():
    return to_input(BOXES)[None].astype(np.float32)


def v8_output():
    b = to_input(BOXES)
    return np.concatenate([b[:, :4], b[:, 4:5] * b[:, 5:]], 1).T[None].astype(np.float32)


def test_letterbox_inverse_is_exact():
    boxed, box = letterbox(IMAGE, (640, 640))
    assert boxed.shape == (640, 640, 3) and box.top == 140 and box.left == 0
    xywh = np.array([[300.0, 200.0, 120.0, 126.0], [1919.0, 1079.0, 3.0, 3.0]])
    fwd = np.column_stack([xywh[:, 0] * box.scale + box.left, xywh[:, 1] * box.scale + box.top, xywh[:, 2:] * box.scale])
    np.testing.assert_allclose(unletterbox(fwd, box), xywh, atol=1e-9)
    odd = np.zeros((333, 517, 3), np.uint8)
    boxed, box = letterbox(odd, (320, 256))
    assert boxed.shape == (256, 320, 3)
    np.testing.assert_allclose(unletterbox(np.array([[box.left + 0.0, box.top + 0.0, 1, 1]]), box)[0, :2], 0, atol=1e-9)


@pytest.mark.parametrize("fmt,output,meta", [
    ("yolov5", v5_output(), {"stride": "64", "names": "{0: 'fully_visible', 1: 'partially_occluded'}"}),
    ("yolov8", v8_output(), {"version": "8.1.0", "task": "detect",
                              "names": "{0: 'fully_visible', 1: 'partially_occluded'}"}),
])
def test_decode_both_layouts_from_metadata(tmp_path, fmt, output, meta):
    det = OnnxDetector(constant_head(tmp_path / "m.onnx", output, metadata=meta))
    assert det.format == fmt
    d = det.detect(IMAGE)
    assert len(d) == 2 and list(d.label) == ["fully_visible", "partially_occluded"]
    np.testing.assert_allclose(np.c_[d.center_x, d.center_y], [[300, 200], [900, 600]], atol=1e-3)
    np.testing.assert_allclose(d.radius, [(120 + 126) / 4, (114 + 120) / 4], atol=1e-3)
    np.testing.assert_allclose(d.score, [0.9 * 0.95, 0.9 * 0.8], atol=1e-5)
    only = det.detect(IMAGE, mapping_only=True)
    assert len(only) == 1 and only.label[0] == "fully_visible"


def test_no_metadata_refuses_to_guess_but_explicit_format_works(tmp_path):
    path = constant_head(tmp_path / "bare.onnx", v5_output()[:, :, :6])  # one class: (1, N, 6)
    with pytest.raises(ValueError, match="does not say"):
        OnnxDetector(path)
    d = OnnxDetector(path, fmt="yolov5", names=["fully_visible"]).detect(IMAGE)
    # one class column: the third box scores 0.9 x 0.2 < 0.5, the overlapping pair keeps its best
    assert len(d) == 1 and abs(d.score[0] - 0.9 * 0.95) < 1e-5


def test_wrong_layout_is_a_clear_error(tmp_path):
    det = OnnxDetector(constant_head(tmp_path / "m.onnx", v8_output()), fmt="yolov5")
    with pytest.raises(ValueError, match="YOLOv5 output must be"):
        det.detect(IMAGE)
    with pytest.raises(ValueError, match="unknown detector format"):
        decode(v8_output(), "yolov9", 2)


def test_nms_is_class_agnostic_and_greedy():
    xyxy = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 9]], float)
    assert list(nms(xyxy, np.array([0.5, 0.9, 0.7, 0.4]), 0.3)) == [1, 2]


def test_detect_command_with_an_onnx_model(tmp_path):
    import json

    import cv2

    from beefilter.cli import main

    model = constant_head(tmp_path / "m.onnx", v5_output(), metadata={"stride": "64", "names": "['fully_visible', 'partially_occluded']"})
    image = tmp_path / "tile.png"
    cv2.imwrite(str(image), IMAGE)
    out = tmp_path / "cells.json"
    assert main(["detect", str(image), "--detector", "onnx", "--model", str(model), "-o", str(out)]) == 0
    cells = json.loads(out.read_text())[str(image)]
    assert [c["label"] for c in cells] == ["fully_visible", "partially_occluded"]
    assert abs(cells[0]["center_x"] - 300) < 1e-3 and set(cells[0]) == {"center_x", "center_y", "radius", "score", "label"}
    assert main(["detect", str(image), "--detector", "onnx", "-o", str(out)]) == 2  # no --model: a clear error
