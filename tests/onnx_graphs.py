"""Tiny ONNX graphs built on the fly (no weights committed) for the front end's tests."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def _save(graph, path: Path, metadata: dict[str, str] | None) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    if metadata:
        helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def constant_head(path: Path, output: np.ndarray, input_hw=(640, 640), metadata: dict[str, str] | None = None) -> Path:
    """A model ``images (1, 3, H, W) -> output``: the constant ``output`` (plus 0 x the input mean,
    so that the input is really consumed)."""
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, *input_hw])
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        helper.make_node("Add", ["head", "nothing"], ["output0"]),
    ]
    inits = [numpy_helper.from_array(output.astype(np.float32), "head"),
             numpy_helper.from_array(np.zeros((), np.float32), "zero")]
    return _save(helper.make_graph(nodes, "head", [images], [out], inits), path, metadata)


def mean_classifier(path: Path, size: int = 128, two_outputs: bool = False, gain: float = 10.0,
                    logits: bool = False) -> Path:
    """A binary classifier ``(1, 3, S, S) -> sigmoid(gain * (0.5 - mean pixel))``: dark crops
    (open cells) score high; with ``two_outputs`` a softmax pair whose index 1 is that score;
    with ``logits`` the raw ``(1, 1)`` logit."""
    images = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, size, size])
    nodes = [
        helper.make_node("ReduceMean", ["input"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Sub", ["half", "m"], ["d"]),
        helper.make_node("Mul", ["d", "gain"], ["logit"]),
    ]
    inits = [numpy_helper.from_array(np.array(0.5, np.float32), "half"),
             numpy_helper.from_array(np.array(gain, np.float32), "gain")]
    if two_outputs:
        nodes += [helper.make_node("Neg", ["logit"], ["neg"]),
                  helper.make_node("Unsqueeze", ["neg", "ax"], ["a"]),
                  helper.make_node("Unsqueeze", ["logit", "ax"], ["b"]),
                  helper.make_node("Concat", ["a", "b"], ["pair"], axis=1),
                  helper.make_node("Softmax", ["pair"], ["prob"], axis=1)]
        inits.append(numpy_helper.from_array(np.array([1], np.int64), "ax"))
        out = helper.make_tensor_value_info("prob", TensorProto.FLOAT, [1, 2])
    else:
        nodes += [helper.make_node("Identity" if logits else "Sigmoid", ["logit"], ["p"]),
                  helper.make_node("Unsqueeze", ["p", "ax"], ["prob"])]
        inits.append(numpy_helper.from_array(np.array([1], np.int64), "ax"))
        out = helper.make_tensor_value_info("prob", TensorProto.FLOAT, [1, 1])
    return _save(helper.make_graph(nodes, "classifier", [images], [out], inits), path, None)
