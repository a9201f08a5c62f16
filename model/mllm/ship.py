"""Ship a trained MLLM: ``python -m model.mllm.ship --checkpoint RUN/checkpoint.pt --out DIR``.

Writes a slim checkpoint (no optimiser state; it still rebuilds the whole MLLM alone, its scene
encoder included), ``tokenizer.json`` (with ``tokenizer_config.json``), ``config.json`` and
``manifest.json``: the encoder it was trained over by version and sha256, the training command,
and the sha256 of every file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from model.mllm.cache import sha256
from model.mllm.checkpoint import load_mllm, save_mllm


def served_version(encoder: dict) -> dict:
    """The version the service reports for the encoder's planner (its folder's manifest), when
    that manifest is of the same model at the same step as the checkpoint the MLLM was trained over."""
    manifest = Path(encoder.get("path", "")).with_name("manifest.json")
    if not manifest.is_file() or "version" not in encoder:
        return {}
    version = json.loads(manifest.read_text()).get("version", "")
    same = version.rsplit("-", 1)[0] == encoder["version"].rsplit("-", 1)[0]
    return {"served_version": version} if same else {}


# a warm start takes these from the checkpoint it starts from; the flags' defaults would mislead
FROM_CHECKPOINT = {"lm_hidden", "lm_layers", "lm_heads", "lm_ffn", "vocab_size", "lm"}


def training_command(args: dict) -> str:
    skip = {"resume"} | (FROM_CHECKPOINT if args.get("init_mllm") or args.get("init_lm") else set())
    given = {k: v for k, v in args.items() if v not in (None, False) and k not in skip}
    flags = (f"--{k.replace('_', '-')} {v}" for k, v in given.items())
    return "python -m model.train_mllm " + " ".join(flags)


def warm_start(args: dict) -> dict:
    """The run a warm start began from (its step and command), where its checkpoint is at hand;
    ``language_from`` when only its language side was taken (``--init-lm``, another encoder)."""
    key = "init_mllm" if args.get("init_mllm") else "init_lm"
    path = args.get(key)
    if not path or not Path(path).is_file():
        return {}
    import torch

    state = torch.load(path, map_location="cpu", weights_only=False)
    origin = {"from": path, "step": state["step"], "sha256": sha256(path)}
    if "args" in state:
        origin["training_command"] = training_command(state["args"])
    return {"warm_start" if key == "init_mllm" else "language_from": origin}


def ship(src: Path, out: Path) -> dict:
    model, tokenizer, state = load_mllm(src)
    out.mkdir(parents=True, exist_ok=True)
    provenance = {k: state[k] for k in ("encoder", "args") if k in state}
    save_mllm(out / "checkpoint.pt", model, tokenizer, state["step"], provenance)
    tokenizer.save_pretrained(out)
    config = {"mllm": model.cfg.to_dict(), "encoder": model.planner_cfg.to_dict()}
    (out / "config.json").write_text(json.dumps(config, indent=1) + "\n")
    files = sorted(p.name for p in out.iterdir() if p.is_file() and p.name != "manifest.json")
    args = provenance.get("args", {})
    manifest = {
        "name": model.cfg.name,
        "version": f"{model.cfg.name}-step{state['step']}-{sha256(out / 'checkpoint.pt')[:8]}",
        "step": state["step"],
        "encoder": provenance.get("encoder", {}) | served_version(provenance.get("encoder", {})),
        "lm": model.cfg.lm.__dict__,
        "training_command": training_command(args),
        **warm_start(args),
        "files": {name: sha256(out / name) for name in files},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.mllm.ship", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    m = ship(Path(args.checkpoint), Path(args.out))
    size = sum((Path(args.out) / f).stat().st_size for f in m["files"]) / 2**20
    print(f"{args.out}: {m['version']}, {len(m['files'])} files, {size:.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
