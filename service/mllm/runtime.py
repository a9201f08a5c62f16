"""The MLLM without torch: its ONNX graphs (``export.mllm``) in ONNX Runtime, its tokenizer in
``tokenizers``, its embedding table in numpy. ``MLLMRuntime`` runs one graph a call; the token
loop is ``service.mllm.generation``.

The folder ``<model_dir>/<name>/mllm/`` holds ``generation.json`` (what the graphs expect and the
sha256 of each file, checked on load), ``scene.onnx``, ``pointer.onnx`` (with a tag pointer),
``decoder.onnx``, ``embeddings.npy`` and ``tokenizer.json``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.mllm.prompt import prompt_text, question_tag
from model.world.camera import CameraRig

FOLDER, GENERATION = "mllm", "generation.json"


class MLLMLoadError(RuntimeError):
    pass


@dataclass
class Scene:
    """One frame's scene tokens: prefix [1, 2 + S, H] (BOS, scene, PLAN) and the tag pointer's
    memory [1, N, C]; a question adds the pointer's token to them."""

    prefix: np.ndarray
    memory: np.ndarray


@dataclass
class Cache:
    """The decoder's keys and values so far, [L, 1, kv_heads, P, D] each."""

    key: np.ndarray
    value: np.ndarray

    @property
    def length(self) -> int:
        return self.key.shape[3]


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


class MLLMRuntime:
    def __init__(self, folder: Path, threads: int = 1):
        """``folder``: the model folder (``artifacts/mllm_tiny``); ``threads``: ONNX Runtime
        intra-op threads of each graph."""
        import onnxruntime as ort
        from tokenizers import Tokenizer

        self.folder = Path(folder) / FOLDER
        path = self.folder / GENERATION
        if not path.is_file():
            raise MLLMLoadError(f"{path} is missing: run python -m export.mllm --model {folder}")
        self.config = cfg = json.loads(path.read_text())
        for name, digest in cfg["files"].items():
            if not (self.folder / name).is_file() or _sha256(self.folder / name) != digest:
                raise MLLMLoadError(f"{self.folder / name} is missing or does not match its sha256")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = threads, 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL

        def session(name: str):
            return ort.InferenceSession(str(self.folder / name), opts, providers=["CPUExecutionProvider"])

        self.scene_graph, self.decoder = session("scene.onnx"), session("decoder.onnx")
        self.pointer = session("pointer.onnx") if cfg["tag_pointer"] else None
        self.embeddings = np.load(self.folder / "embeddings.npy")  # [V, H]
        self.tokenizer = Tokenizer.from_file(str(self.folder / "tokenizer.json"))
        self.name, self.version = Path(folder).name, cfg["version"]  # served by its folder's name
        self.image_size: tuple[int, int] = tuple(cfg["image_size"])
        self.state_shape: tuple[int, ...] = tuple(cfg["state_shape"])
        self.eos_id, self.max_len = cfg["eos_id"], cfg["max_len"]
        self.scene_len = cfg["scene_len"]  # positions before the prompt: BOS, scene, PLAN, pointer
        self._cache_dims = tuple(cfg["cache_shape"])  # (L, kv_heads, D)
        outer = Path(folder) / "manifest.json"  # the served planner whose stream state fits its encoder
        manifest = json.loads(outer.read_text()) if outer.is_file() else {}
        self.encoder_version: str | None = manifest.get("encoder", {}).get("served_version")

    def scene(self, images: np.ndarray, ego2img: np.ndarray, command: int, prev_bev: np.ndarray | None
              ) -> tuple[Scene, np.ndarray]:  # fmt: skip
        """images uint8 [6, H, W, 3] at the model's size, ego2img [6, 4, 4], the stream's previous
        state or None -> (the scene tokens, this frame's stream state [*state_shape])."""
        feed = {
            "images": np.ascontiguousarray(images.transpose(0, 3, 1, 2)[None]),  # [1, 6, 3, H, W]
            "ego2img": np.asarray(ego2img, np.float32)[None],
            "command": np.array([command], np.int64),
            "prev_bev": (np.zeros(self.state_shape, np.float32) if prev_bev is None else prev_bev)[None],
            "has_prev": np.array([float(prev_bev is not None)], np.float32),
        }
        prefix, memory, bev = self.scene_graph.run(None, feed)
        return Scene(prefix, memory), bev[0]

    def prompt_ids(self, question: str) -> list[int]:
        return self.tokenizer.encode(prompt_text(question), add_special_tokens=False).ids

    def embed(self, ids: list[int]) -> np.ndarray:
        """Token ids -> [1, T, H] rows of the embedding table."""
        return self.embeddings[np.asarray(ids, np.int64)][None]

    def prefill_embeds(self, scene: Scene, question: str, ids: list[int]) -> np.ndarray:
        """[1, scene_len + T, H]: the scene, the pointer's token for the question's tag, the prompt."""
        parts = [scene.prefix]
        if self.pointer is not None:
            tag = np.asarray([question_tag(question)], np.float32)
            parts.append(self.pointer.run(None, {"tag": tag, "memory": scene.memory})[0])
        return np.concatenate([*parts, self.embed(ids)], 1).astype(np.float32)

    def empty_cache(self) -> Cache:
        layers, heads, dim = self._cache_dims
        empty = np.zeros((layers, 1, heads, 0, dim), np.float32)
        return Cache(empty, empty)

    def decode(self, embeds: np.ndarray, cache: Cache) -> tuple[np.ndarray, Cache]:
        """embeds [1, T, H] after ``cache`` -> (logits of the last position [V], the longer cache)."""
        feed = {"inputs_embeds": embeds, "past_key": cache.key, "past_value": cache.value}
        logits, key, value = self.decoder.run(None, feed)
        return logits[0, -1], Cache(key, value)

    def warmup(self) -> None:
        h, w = self.image_size
        scene, _ = self.scene(np.zeros((6, h, w, 3), np.uint8), CameraRig.build(h, w).ego2img, 2, None)
        ids = self.prompt_ids("What is ahead?")
        logits, cache = self.decode(self.prefill_embeds(scene, "What is ahead?", ids), self.empty_cache())
        self.decode(self.embed([int(np.argmax(logits))]), cache)
