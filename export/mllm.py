"""Export the MLLM for /ask: ``python -m export.mllm --model artifacts/mllm_tiny``.

Writes ``<model>/mllm/`` (DESIGN §6-§7): ``scene.onnx``, ``pointer.onnx`` (with a tag pointer),
``decoder.onnx`` (prefill and decode step in one graph, KV cache as tensors), ``embeddings.npy``,
``tokenizer.json`` and ``generation.json`` (what the runtime needs, with every file's sha256), and
adds those files to the model's ``manifest.json``. Then checks the torch-free runtime
(``service.mllm``) against PyTorch: the logits of a prefill and of decode steps within
``LOGIT_TOL``, and greedy answers token for token identical to ``model.mllm.generate`` on random
scenes; it refuses to write a folder that fails.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from export.manifest import sha256
from export.mllm_graph import (
    DECODER_INPUTS,
    DECODER_OUTPUTS,
    POINTER_INPUTS,
    POINTER_OUTPUTS,
    SCENE_INPUTS,
    SCENE_OUTPUTS,
    DecoderStep,
    PointerGraph,
    SceneGraph,
    cache_shape,
    embedding_table,
    plain_lm,
)
from model.mllm.checkpoint import load_mllm
from model.mllm.generate import generate
from model.mllm.model import MLLM
from model.mllm.pointer import question_tags
from model.mllm.sampling import Sampling
from model.world.camera import CAMERAS, CameraRig
from service.mllm.generation import Generation
from service.mllm.runtime import FOLDER, GENERATION, MLLMRuntime

LOGIT_TOL = 1e-3  # |ONNX Runtime - PyTorch| of any logit; greedy tokens must match exactly
QUESTIONS = (
    "What is the class of <c1,CAM_FRONT,800.0,500.0>?",
    "Is <c2,CAM_BACK,400.0,450.0> moving?",
    "What should the ego vehicle do next?",
    "How many cars are within 20 m?",
)


def _export(
    module: torch.nn.Module, path: Path, inputs: dict, outputs: tuple[str, ...], dynamic: dict
) -> None:
    quiet = contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO())
    with warnings.catch_warnings(), quiet[0], quiet[1]:
        warnings.simplefilter("ignore")  # the exporter's chatter
        torch.onnx.export(module, (), path, kwargs=inputs, dynamo=True, input_names=list(inputs),
                          output_names=list(outputs), dynamic_shapes=dynamic, optimize=True,
                          external_data=False)  # fmt: skip


def scene_inputs(mllm: MLLM, batch: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random frames at the encoder's size (batch >= 2 for export: an axis of size 1 is fixed)."""
    h, w = mllm.planner_cfg.image_size
    g = torch.Generator().manual_seed(seed)
    return {
        "images": torch.randint(0, 256, (batch, len(CAMERAS), 3, h, w), dtype=torch.uint8, generator=g),
        "ego2img": torch.from_numpy(CameraRig.build(h, w).ego2img)[None].repeat(batch, 1, 1, 1),
        "command": torch.arange(batch) % 3,
        "prev_bev": torch.randn(batch, *mllm.planner.state_shape, generator=g),
        "has_prev": torch.ones(batch),
    }


@torch.no_grad()
def export_graphs(mllm: MLLM, tokenizer, out: Path) -> dict:
    """Write every file of the mllm folder but generation.json; returns generation.json's content."""
    out.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim("batch", min=1, max=64)
    scene = scene_inputs(mllm)
    assert tuple(scene) == SCENE_INPUTS
    _export(SceneGraph(mllm), out / "scene.onnx", scene, SCENE_OUTPUTS, {k: {0: batch} for k in scene})
    prefix, memory, _ = SceneGraph(mllm)(**scene)
    if mllm.pointer is not None:
        tag = question_tags(list(QUESTIONS[:2]))
        inputs = dict(zip(POINTER_INPUTS, (tag, memory), strict=True))
        dynamic = {"tag": {0: batch}, "memory": {0: batch}}
        _export(PointerGraph(mllm), out / "pointer.onnx", inputs, POINTER_OUTPUTS, dynamic)
    lm = plain_lm(mllm)
    past = torch.randn(cache_shape(lm, 2, 5))
    tokens, seen = torch.export.Dim("tokens", min=1, max=4096), torch.export.Dim("past", min=0, max=4096)
    dec = dict(zip(DECODER_INPUTS, (torch.randn(2, 3, prefix.shape[2]), past, past.clone()), strict=True))
    _export(DecoderStep(lm), out / "decoder.onnx", dec, DECODER_OUTPUTS,
            {"inputs_embeds": {0: batch, 1: tokens}, "past_key": {1: batch, 3: seen},
             "past_value": {1: batch, 3: seen}})  # fmt: skip
    np.save(out / "embeddings.npy", embedding_table(lm).numpy().astype(np.float32))
    tokenizer.backend_tokenizer.save(str(out / "tokenizer.json"))
    layers, _, heads, _, dim = cache_shape(lm, 1, 0)
    return {
        "name": mllm.cfg.name,
        "image_size": list(mllm.planner_cfg.image_size),
        "state_shape": list(mllm.planner.state_shape),
        "tag_pointer": mllm.pointer is not None,
        "scene_len": mllm.cfg.scene_len,
        "max_len": int(lm.config.max_position_embeddings),
        "eos_id": int(tokenizer.eos_token_id),
        "cache_shape": [layers, heads, dim],
        "logit_tol": LOGIT_TOL,
    }


@torch.no_grad()
def parity(mllm: MLLM, tokenizer, folder: Path, scenes: int = 2, max_new_tokens: int = 24) -> dict:
    """The runtime in ``folder`` against PyTorch on random scenes and ``QUESTIONS``: the largest
    logit difference (prefill and every decode step) and how many greedy answers differ."""
    rt = MLLMRuntime(folder.parent)
    worst, differ, answers = 0.0, 0, 0
    for seed in range(scenes):
        x = scene_inputs(mllm, batch=1, seed=seed + 1)
        x["has_prev"] = torch.zeros(1)
        beam = mllm.beam(x["images"], x["ego2img"], x["command"], None, None)
        scene, _ = rt.scene(x["images"][0].permute(0, 2, 3, 1).numpy(), x["ego2img"][0].numpy(),
                            int(x["command"][0]), None)  # fmt: skip
        for q in QUESTIONS:
            ref = generate(mllm, beam, q, tokenizer, Sampling(max_new_tokens, ignore_eos=True))
            emb, ids = mllm.lm.get_input_embeddings(), rt.prompt_ids(q)
            seq = torch.cat(
                [mllm.prefix(beam, question_tags([q])), emb(torch.tensor([ids + ref["tokens"][:-1]]))], 1
            )
            ref_logits = mllm.lm(inputs_embeds=seq).logits[0, -len(ref["tokens"]) :].numpy()  # [n, V]
            logits, cache = rt.decode(rt.prefill_embeds(scene, q, rt.prompt_ids(q)), rt.empty_cache())
            got = [logits]
            for tok in ref["tokens"][:-1]:
                logits, cache = rt.decode(rt.embed([tok]), cache)
                got.append(logits)
            worst = max(worst, float(np.abs(np.stack(got) - ref_logits).max()))
            greedy = Generation(rt, scene, q, Sampling(max_new_tokens))
            list(greedy)
            ref = generate(mllm, beam, q, tokenizer, Sampling(max_new_tokens))
            differ += greedy.answer.tokens != ref["tokens"] or greedy.answer.text != ref["text"]
            answers += 1
    return {"max_logit_diff": worst, "greedy_answers": answers, "greedy_differ": differ}


def export_mllm(checkpoint: Path, model_dir: Path) -> dict:
    """Export, check, and only then move the folder into ``model_dir``; returns the parity figures."""
    mllm, tokenizer, state = load_mllm(checkpoint)
    if mllm.cfg.question_queries:  # pointer.onnx takes the tag alone; the service would need the question too
        raise ValueError("an MLLM with question queries (model/mllm/pointer.py) is not exported yet")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / FOLDER
        gen = export_graphs(mllm, tokenizer, out)
        gen["files"] = {p.name: sha256(p) for p in sorted(out.iterdir())}
        gen["version"] = f"{gen['name']}-step{state.get('step', 0)}-{gen['files']['decoder.onnx'][:8]}"
        (out / GENERATION).write_text(json.dumps(gen, indent=1) + "\n")
        check = parity(mllm, tokenizer, out)
        if check["greedy_differ"] or not check["max_logit_diff"] <= LOGIT_TOL:
            raise ValueError(f"the ONNX MLLM does not match PyTorch: {check}")
        gen["parity"] = check
        (out / GENERATION).write_text(json.dumps(gen, indent=1) + "\n")  # not hashed: it holds the hashes
        shutil.rmtree(model_dir / FOLDER, ignore_errors=True)
        shutil.copytree(out, model_dir / FOLDER)
    manifest_path = model_dir / "manifest.json"
    if manifest_path.is_file():  # the model's own manifest lists every file it holds
        manifest = json.loads(manifest_path.read_text())
        files = {k: v for k, v in manifest.get("files", {}).items() if not k.startswith(f"{FOLDER}/")}
        manifest["files"] = files | {f"{FOLDER}/{k}": v for k, v in gen["files"].items()}
        manifest["mllm_version"] = gen["version"]
        manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    return gen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.mllm", description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, required=True, help="the MLLM's folder, e.g. artifacts/mllm_tiny")
    p.add_argument("--checkpoint", type=Path, help="default: the folder's checkpoint.pt")
    args = p.parse_args(argv)
    ckpt = args.checkpoint or args.model / "checkpoint.pt"
    if not ckpt.is_file():
        print(f"no MLLM checkpoint at {ckpt}", file=sys.stderr)
        return 2
    try:
        gen = export_mllm(ckpt, args.model)
    except ValueError as err:
        print(f"export failed: {err}", file=sys.stderr)
        return 1
    size = sum(f.stat().st_size for f in (args.model / FOLDER).iterdir()) / 2**20
    par = gen["parity"]
    print(f"{args.model / FOLDER}: {gen['version']}, {size:.1f} MiB; greedy answers identical to PyTorch "
          f"({par['greedy_answers']} answers), logits within {par['max_logit_diff']:.1e} "
          f"(tolerance {LOGIT_TOL})")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
