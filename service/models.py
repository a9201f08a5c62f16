"""The model repository: each ``<model_dir>/<name>/`` holds ``manifest.json`` and ``planner.onnx``
(written by ``python -m export``), and for a stage-2 model ``dual.onnx`` (``python -m export.dual``).
Loading checks each graph's sha256 against the manifest, opens one ONNX Runtime session a graph
and warms it; ``run`` plans a batch of frames in one call, ``run_dual`` in dual mode.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from model.world.camera import CameraRig

PLANNER, INT8, DUAL, MANIFEST = "planner.onnx", "planner.int8.onnx", "dual.onnx", "manifest.json"


class ModelLoadError(RuntimeError):
    pass


@dataclass
class PlanInput:
    """One frame: images uint8 [6, H, W, 3] at the model's size, ego2img float32 [6, 4, 4] for
    that size, command (0 right, 1 left, 2 straight), ego_status [3] or None, prev_bev or None."""

    images: np.ndarray
    ego2img: np.ndarray
    command: int
    ego_status: np.ndarray | None = None
    prev_bev: np.ndarray | None = None


class Spin(StrEnum):
    """When ONNX Runtime's intra-op threads busy-wait for work instead of sleeping."""

    OFF = "off"  # never: each parallel section of a run wakes them, which is dear on a VM
    RUN = "run"  # within a run only; they sleep once it returns (session.force_spinning_stop)
    ALWAYS = "always"  # ONNX Runtime's default: on after each run too, holding a core from decoding


class ServedModel:
    def __init__(self, folder: Path, threads: int, int8: bool = False, spin: Spin = Spin.RUN):
        """``int8``: serve ``planner.int8.onnx`` (``python -m export.quantize`` keeps one only where
        it is faster and costs under 5% of L2) instead of the float graph. ``spin``: when ONNX
        Runtime's intra-op threads busy-wait (``Settings.ort_spin``)."""
        import onnxruntime as ort

        self.folder = folder
        name = INT8 if int8 else PLANNER
        manifest_path, graph = folder / MANIFEST, folder / name
        if not (manifest_path.is_file() and graph.is_file()):
            hint = f"make quantize-{folder.name}" if int8 else "python -m export"
            raise ModelLoadError(f"{folder} needs {MANIFEST} and {name}: run {hint}")
        self.manifest = json.loads(manifest_path.read_text())
        self.sha256 = self._check(graph)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        # a pool thread spinning after a run holds the core the next request's decoding needs
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0" if spin == Spin.OFF else "1")
        if spin == Spin.RUN:
            opts.add_session_config_entry("session.force_spinning_stop", "1")
        # export saved the graph at the portable "extended" level; "all" adds the NCHWc layout
        # transforms, tuned to this CPU's vector width (ONNX Runtime warns against saving those),
        # so they are applied here, once per session: on Tiny they halve the latency
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(str(graph), opts, providers=["CPUExecutionProvider"])
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.outputs = [o.name for o in self.session.get_outputs()]
        # dual mode (a stage-2 model's dual.onnx, the manifest names it): the same inputs, both branches
        self.dual = None
        if DUAL in self.manifest["files"]:
            self._check(folder / DUAL)
            self.dual = ort.InferenceSession(str(folder / DUAL), opts, providers=["CPUExecutionProvider"])
            self.dual_inputs = [i.name for i in self.dual.get_inputs()]
            self.dual_outputs = [o.name for o in self.dual.get_outputs()]
        m = self.manifest
        self.name, self.version = m["name"], m["version"] + ("-int8" if int8 else "")
        self.image_size: tuple[int, int] = tuple(m["image_size"])
        self.uses_ego_status, self.temporal = m["uses_ego_status"], m["temporal"]
        # the stream state, as the graph declares it (the BEV, and with odometry the ground map)
        specs = {spec["name"]: spec["shape"][1:] for spec in m["inputs"]}
        self.state_shape = tuple(specs.get("prev_bev", ()))
        self.default_ego2img = CameraRig.build(*self.image_size).ego2img
        self.waypoint_times = m["waypoint_times_s"]
        # bytes of one frame's inputs in the V2 binary form: a binary request's length gives its batch
        dtypes = {"uint8": 1, "float32": 4, "int64": 8}
        self.row_bytes = sum(
            int(np.prod(s["shape"][1:], dtype=np.int64)) * dtypes[s["dtype"]]
            for s in m["inputs"]
            if s["name"] in self.inputs
        )

    def _check(self, graph: Path) -> str:
        """The graph's sha256, refused unless the manifest holds the same."""
        if not graph.is_file():
            raise ModelLoadError(f"{graph} is missing (its manifest names it)")
        with open(graph, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        if digest != self.manifest["files"].get(graph.name):
            raise ModelLoadError(f"{graph} does not match the sha256 in its manifest")
        return digest

    def run_dual(self, feed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """dual.onnx on a feed (``feed``'s inputs; it takes no ego status): trajectory,
        mllm_trajectory and bev, by name."""
        out = self.dual.run(None, {k: feed[k] for k in self.dual_inputs})
        return dict(zip(self.dual_outputs, out, strict=True))

    def run(self, frames: list[PlanInput]) -> list[dict[str, np.ndarray]]:
        """Plan a batch: one dict of output arrays (batch axis dropped) per frame, in order."""
        out = self.run_feed(self.feed(frames))
        return [{k: v[i] for k, v in out.items()} for i in range(len(frames))]

    def run_feed(self, feed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The graph on a feed of any batch: every output, by name."""
        return dict(zip(self.outputs, self.session.run(None, feed), strict=True))

    def feed(self, frames: list[PlanInput]) -> dict[str, np.ndarray]:
        """The graph's inputs for a batch of frames (what a KServe V2 client would send)."""
        feed = {
            "images": np.stack([f.images for f in frames]).transpose(0, 1, 4, 2, 3),  # [B, 6, 3, H, W]
            "ego2img": np.stack([f.ego2img for f in frames]).astype(np.float32),
            "command": np.array([f.command for f in frames], dtype=np.int64),
        }
        if self.uses_ego_status:
            feed["ego_status"] = np.stack([f.ego_status for f in frames]).astype(np.float32)
        if self.temporal:
            zeros = np.zeros(self.state_shape, np.float32)
            feed["prev_bev"] = np.stack([zeros if f.prev_bev is None else f.prev_bev for f in frames])
            feed["has_prev"] = np.array([float(f.prev_bev is not None) for f in frames], np.float32)
        feed["images"] = np.ascontiguousarray(feed["images"])
        return {k: feed[k] for k in self.inputs}

    def warmup(self, runs: int, batch: int = 1, dual: bool = False) -> None:
        """``runs`` batches of blank frames through planner.onnx, or dual.onnx with ``dual``."""
        h, w = self.image_size
        frame = PlanInput(np.zeros((6, h, w, 3), np.uint8), self.default_ego2img, 2, np.zeros(3, np.float32))
        for _ in range(runs):
            if dual:
                self.run_dual(self.feed([frame] * batch))
            else:
                self.run([frame] * batch)


def load_model(
    model_dir: Path, name: str, threads: int, int8: bool = False, spin: Spin = Spin.RUN
) -> ServedModel:
    """One model from the repository; any failure (missing, tampered, unreadable graph) is a
    ModelLoadError that says which file and why."""
    folder = Path(model_dir) / name
    if not folder.is_dir():
        raise ModelLoadError(f"no model folder {folder} (see DIMA_MODEL_DIR, DIMA_MODELS)")
    try:
        return ServedModel(folder, threads, int8, spin)
    except ModelLoadError:
        raise
    except Exception as err:  # onnxruntime's own errors (a corrupt graph) and bad manifests
        raise ModelLoadError(f"{folder}: {type(err).__name__}: {err}") from err
