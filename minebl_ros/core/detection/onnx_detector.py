"""Ball detector that runs a BallNet ONNX model (``models/ballnet.onnx``) with onnxruntime on the CPU.

The model sees the whole 848x480 grey frame (from colour, or the infrared image as it is) at full
resolution, so a ball of 1.5 to 2 px radius keeps its pixels; no letterbox or tiling is needed.
It outputs, at stride 4, a ball-centre heatmap, a sub-cell offset and the log radius. Decoding:
every cell whose heat is above the score threshold proposes a ball at ``4 * (cell + offset) + 1.5``
px; a distance NMS, best first, keeps a proposal unless a kept one lies closer than the larger of
their radii (and ``nms_min_px``). The suppression is in pixels, not cells: a 3x3 local-maximum
rule on the heatmap would also drop the second of two far balls 4 to 8 px apart, whose centres
fall in neighbouring cells, while the cells one ball lights all regress to the same centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from minebl_ros.core.detection.classical import Detection, to_grey
from minebl_ros.core.errors import MineblError

STRIDE = 4
PAD_MULTIPLE = 16
DEFAULT_MODEL = Path(__file__).resolve().parents[3] / "models" / "ballnet.onnx"


class OnnxDetectorError(MineblError, ValueError):
    """Unusable model file, thread count, threshold or image."""


@dataclass(frozen=True)
class OnnxParams:
    """Run-time settings of :class:`OnnxDetector`; score_threshold None takes the model's own."""

    num_threads: int = 1
    score_threshold: float | None = None
    nms_min_px: float = 3.0  # detections nearer than max(this, their radii) are one ball
    max_detections: int = 256

    def __post_init__(self) -> None:
        if not 1 <= self.num_threads <= 64:
            raise OnnxDetectorError(f"num_threads must be in [1, 64], got {self.num_threads}")
        if self.score_threshold is not None and not 0.0 < self.score_threshold < 1.0:
            raise OnnxDetectorError(f"score_threshold must be in (0, 1), got {self.score_threshold}")
        if self.max_detections < 1:
            raise OnnxDetectorError(f"max_detections must be >= 1, got {self.max_detections}")


def default_model_path() -> Path:
    """The shipped model: in the source tree, else in the installed share/minebl_ros/models."""
    if DEFAULT_MODEL.is_file():
        return DEFAULT_MODEL
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("minebl_ros")) / "models" / "ballnet.onnx"
    except Exception:  # noqa: BLE001 - no ROS install: the source path, whose absence is reported on load
        return DEFAULT_MODEL


class OnnxDetector:
    """Load a BallNet ONNX file once; :meth:`detect` on RGB or grey uint8 frames."""

    def __init__(self, model_path: str | Path | None = None, params: OnnxParams = OnnxParams()) -> None:
        path = Path(model_path) if model_path else default_model_path()
        if not path.is_file():
            raise OnnxDetectorError(f"model file {str(path)!r} does not exist")
        so = ort.SessionOptions()
        so.intra_op_num_threads = params.num_threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self._session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types
            raise OnnxDetectorError(f"model file {str(path)!r} cannot be loaded: {exc}") from exc
        inputs = self._session.get_inputs()
        if len(inputs) != 1 or inputs[0].type != "tensor(uint8)" or len(inputs[0].shape) != 4:
            raise OnnxDetectorError(f"model {str(path)!r} must take one (N, 1, H, W) uint8 input")
        self._input = inputs[0].name
        meta = self._session.get_modelmeta().custom_metadata_map
        thr = params.score_threshold
        if thr is None:
            thr = float(meta.get("score_threshold", 0.5))
        self.path = path
        self.params = params
        self.score_threshold = thr
        self._logit_thr = math.log(thr / (1.0 - thr))
        self.metadata = dict(meta)

    def raw(self, grey: np.ndarray) -> np.ndarray:
        """The model's (4, H/4, W/4) output for a grey uint8 frame (padded to a multiple of 16)."""
        h, w = grey.shape
        ph, pw = -h % PAD_MULTIPLE, -w % PAD_MULTIPLE
        if ph or pw:
            grey = cv2.copyMakeBorder(grey, 0, ph, 0, pw, cv2.BORDER_REPLICATE)
        x = np.ascontiguousarray(grey)[None, None]
        return self._session.run(None, {self._input: x})[0][0]

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Balls in an RGB (H, W, 3) or grey (H, W) uint8 frame, best score first."""
        try:
            grey = to_grey(image)
        except ValueError as exc:
            raise OnnxDetectorError(str(exc)) from exc
        maps = self.raw(grey)
        return decode(maps, self._logit_thr, grey.shape, self.params)


def decode(maps: np.ndarray, logit_thr: float, shape: tuple[int, int], params: OnnxParams) -> list[Detection]:
    """Cells of the heatmap above logit_thr -> detections in image pixels, after distance NMS."""
    heat = maps[0]
    ys, xs = np.nonzero(heat > logit_thr)
    if len(ys) == 0:
        return []
    u = STRIDE * (xs + maps[1, ys, xs]) + 1.5
    v = STRIDE * (ys + maps[2, ys, xs]) + 1.5
    r = np.exp(np.clip(maps[3, ys, xs], -2.0, 5.0))
    logits = heat[ys, xs]
    h, w = shape
    ok = (u > -1.0) & (u < w) & (v > -1.0) & (v < h)
    order = np.argsort(-logits[ok], kind="stable")
    u, v, r, logits = u[ok][order], v[ok][order], r[ok][order], logits[ok][order]
    floor = np.maximum(r, params.nms_min_px)
    alive = np.ones(len(u), dtype=bool)
    kept: list[int] = []
    for i in range(len(u)):  # memory linear in the proposals, whatever the threshold lets through
        if not alive[i]:
            continue
        kept.append(i)
        if len(kept) >= params.max_detections:
            break
        alive &= np.hypot(u - u[i], v - v[i]) >= np.maximum(floor, r[i])
    score = 1.0 / (1.0 + np.exp(-logits[kept]))
    return [Detection(float(u[i]), float(v[i]), float(r[i]), float(sc)) for i, sc in zip(kept, score, strict=True)]
