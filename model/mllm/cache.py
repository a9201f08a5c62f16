"""BEAM tokens of a split, computed once by a frozen scene encoder: what the MLLM trains on
while the encoder is frozen (this stage), so a step costs the LM alone, not six camera images.

``python -m model.mllm.cache --checkpoint artifacts/tiny/checkpoint.pt --data data/world --split train``
writes ``DATA/beam-<encoder version>/<split>/`` (float16 ``.npy`` arrays, one row per sample, and
``meta.json`` naming the encoder by version and sha256). Each frame is encoded as a stream would
encode it: fused with its previous keyframe when it has one.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from model.data import WorldDataset, collate

# the BEAM tokens, and stage 1's own p_vis and plan (the planner the MLLM is compared with)
KEYS = ("bev_tokens", "agent_tokens", "map_tokens", "ego_tokens", "p_vis", "trajectory")


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def encoder_version(state: dict, digest: str) -> str:
    return f"{state['config']['name']}-step{state['step']}-{digest[:8]}"


def cache_dir(data: str | Path, version: str, split: str) -> Path:
    return Path(data) / f"beam-{version}" / split


@torch.no_grad()
def write_cache(planner, data: str, split: str, out: Path, meta: dict, batch_size: int = 16) -> Path:
    ds = WorldDataset(data, split)
    n = len(ds)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {}
    loader = DataLoader(ds, batch_size=batch_size, collate_fn=collate, num_workers=1)
    planner.eval()
    i = 0
    for batch in tqdm(loader, total=-(-n // batch_size), unit="batch", desc=f"BEAM {split}"):
        prev = planner.lift_bev(batch["prev_images"], batch["ego2img"])
        o = planner(
            batch["images"], batch["ego2img"], batch["command"], batch["ego_status"], prev, batch["has_prev"]
        )
        for k in KEYS:
            v = o[k].numpy().astype(np.float16)
            if k not in arrays:
                arrays[k] = np.lib.format.open_memmap(
                    out / f"{k}.tmp.npy", "w+", np.float16, (n, *v.shape[1:])
                )
            arrays[k][i : i + len(v)] = v
        i += len(batch["images"])
    for k, a in arrays.items():
        a.flush()
        (out / f"{k}.tmp.npy").replace(out / f"{k}.npy")
    (out / "meta.json").write_text(json.dumps(meta | {"samples": n}, indent=2))  # last: marks it complete
    return out


def ensure_cache(checkpoint: str, data: str, split: str) -> Path:
    """The cache for this encoder and split, written first if it is not there yet."""
    from model.checkpoint import load_model

    digest = sha256(checkpoint)
    planner, state = load_model(checkpoint)
    version = encoder_version(state, digest)
    out = cache_dir(data, version, split)
    if (out / "meta.json").exists():
        return out
    meta = {"encoder": str(checkpoint), "version": version, "sha256": digest, "split": split}
    return write_cache(planner, data, split, out, meta)


class BeamCache:
    """Random access to a cached split: ``cache[i]`` -> {bev, agent, map, ego} float32 tensors."""

    def __init__(self, path: str | Path):
        path = Path(path)
        if not (path / "meta.json").exists():
            raise FileNotFoundError(f"no complete BEAM cache at {path}")
        self.meta = json.loads((path / "meta.json").read_text())
        self.arrays = {k: np.load(path / f"{k}.npy", mmap_mode="r") for k in KEYS}

    def __len__(self) -> int:
        return self.meta["samples"]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        a = self.arrays
        return {
            "bev": torch.from_numpy(np.asarray(a["bev_tokens"][i], np.float32)),
            "agent": torch.from_numpy(np.asarray(a["agent_tokens"][i], np.float32)),
            "map": torch.from_numpy(np.asarray(a["map_tokens"][i], np.float32)),
            "ego": torch.from_numpy(np.asarray(a["ego_tokens"][i], np.float32)),
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.mllm.cache", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="the stage-1 planner whose encoder gives the tokens")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="train")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    try:
        print(ensure_cache(args.checkpoint, args.data, args.split))
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
