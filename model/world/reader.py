"""Reading a generated split: random access by index and shuffled streaming by shard.

Images stay memory-mapped (the OS page cache does the buffering); the small label arrays of
every shard are loaded once. ``iter_batches`` visits shards in a shuffled order and samples
within a shard in a shuffled order, so reads stay sequential-ish on disk.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from model.world.dataset import ARRAY_KEYS


class WorldReader:
    def __init__(self, root: str | Path, split: str):
        self.root = Path(root) / split
        index_path = self.root / "index.json"
        if not index_path.exists():
            raise FileNotFoundError(
                f"{index_path} not found: run `python -m model.world generate --split {split}`"
            )
        self.index = json.loads(index_path.read_text())
        self.image_size = tuple(self.index["image_size"])
        self._images: list[np.ndarray] = []
        self._labels: list[dict[str, np.ndarray]] = []
        self.meta: list[dict] = []
        starts = []
        for shard in self.index["shards"]:
            name = shard["name"]
            starts.append(len(self.meta))
            self._images.append(np.load(self.root / f"{name}.images.npy", mmap_mode="r"))
            with np.load(self.root / f"{name}.labels.npz") as z:
                self._labels.append({k: z[k] for k in ARRAY_KEYS})
            self.meta += [
                json.loads(line) for line in (self.root / f"{name}.meta.jsonl").read_text().splitlines()
            ]
        self._starts = np.array(starts + [len(self.meta)])
        # neighbours in time: the previous and next keyframes of the same scene (-1 if none)
        scene = np.array([m["scene"] for m in self.meta])
        frame = np.array([m["frame"] for m in self.meta])
        same_prev = np.concatenate([[False], (scene[1:] == scene[:-1]) & (frame[1:] == frame[:-1] + 1)])
        self.prev_index = np.where(same_prev, np.arange(len(scene)) - 1, -1)
        same_next = np.concatenate([same_prev[1:], [False]])
        self.next_index = np.where(same_next, np.arange(len(scene)) + 1, -1)

    def __len__(self) -> int:
        return len(self.meta)

    def identity(self) -> dict:
        """What a checkpoint records of the split it trained on: which world (seed, image size)
        and how many frames, which the folder's name does not say."""
        return {"split": self.root.name, "seed": self.index["seed"], "image_size": list(self.image_size),
                "samples": len(self)}  # fmt: skip

    def _locate(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        shard = int(np.searchsorted(self._starts, i, side="right") - 1)
        return shard, i - int(self._starts[shard])

    def __getitem__(self, i: int) -> dict:
        """Sample i: the arrays of DESIGN §3 plus its metadata (scenario, tags, QA, neighbours)."""
        sample = self.labels(i)
        shard, j = self._locate(int(i))
        sample["images"] = np.asarray(self._images[shard][j])
        return sample

    def labels(self, i: int) -> dict:
        """Sample i without its images (cheap: the label arrays are in memory)."""
        shard, j = self._locate(int(i))
        sample = {k: v[j] for k, v in self._labels[shard].items()}
        sample.update(self.meta[i])
        sample["prev_index"], sample["next_index"] = int(self.prev_index[i]), int(self.next_index[i])
        return sample

    def indices(self, tag: str | None = None, scenario: str | None = None) -> np.ndarray:
        """Indices of the samples carrying ``tag`` and/or of ``scenario``: the tagged splits."""
        keep = [
            i
            for i, m in enumerate(self.meta)
            if (tag is None or tag in m["tags"]) and (scenario is None or m["scenario"] == scenario)
        ]
        return np.array(keep, dtype=np.int64)

    def iter_batches(
        self,
        batch_size: int,
        shuffle: bool = True,
        seed: int = 0,
        keys: tuple[str, ...] = ("images", *ARRAY_KEYS),
    ) -> Iterator[dict[str, np.ndarray]]:
        """Batches of stacked arrays (one epoch). The last batch may be smaller."""
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self._images)) if shuffle else np.arange(len(self._images))
        buf: list[int] = []
        for shard in order:
            a, b = int(self._starts[shard]), int(self._starts[shard + 1])
            idx = rng.permutation(np.arange(a, b)) if shuffle else np.arange(a, b)
            for i in idx:
                buf.append(int(i))
                if len(buf) == batch_size:
                    yield self.batch(buf, keys)
                    buf = []
        if buf:
            yield self.batch(buf, keys)

    def batch(self, idx: list[int], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
        """The samples ``idx``, their arrays ``keys`` stacked, and their ``index``."""
        out: dict[str, list] = {k: [] for k in keys}
        for i in idx:
            shard, j = self._locate(i)
            for k in keys:
                out[k].append(self._images[shard][j] if k == "images" else self._labels[shard][k][j])
        batch = {k: np.stack(v) for k, v in out.items()}
        batch["index"] = np.array(idx, dtype=np.int64)
        return batch
