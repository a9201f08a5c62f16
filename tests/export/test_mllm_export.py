"""The torch-free MLLM (``export.mllm`` graphs run by ``service.mllm``) against PyTorch: greedy
answers token for token identical to ``model.mllm.generate`` on val frames (fused with their
previous keyframe, as ``model.ask`` encodes them), and the prefill's logits within ``LOGIT_TOL``
(1e-3); for the few-step MLLM of the tests and for the shipped ``artifacts/mllm_tiny``."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from export.mllm import LOGIT_TOL
from model.ask import encode_frame, frame_tensors
from model.mllm.checkpoint import load_mllm
from model.mllm.generate import generate
from model.mllm.pointer import question_tags
from model.mllm.sampling import Sampling
from model.world.reader import WorldReader
from service.mllm.generation import Generation
from service.mllm.runtime import MLLMLoadError, MLLMRuntime

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "artifacts" / "mllm_tiny"


def runtime_scene(rt: MLLMRuntime, reader: WorldReader, i: int):
    """The scene tokens of frame i as the service computes them: the previous keyframe's state
    from the scene graph, then this frame fused with it."""

    def arrays(j):
        t = frame_tensors(reader, j)
        return t["images"][0].permute(0, 2, 3, 1).numpy(), t["ego2img"][0].numpy(), int(t["command"][0])

    prev, j = None, int(reader.prev_index[i])
    if j >= 0:
        images, _, command = arrays(j)
        _, prev = rt.scene(images, arrays(i)[1], command, None)  # model.ask lifts it with frame i's rig
    return rt.scene(*arrays(i), prev)[0]


def compare(checkpoint: Path, folder: Path, reader: WorldReader, frames: list[int], tokens: int) -> tuple:
    """(answers compared, answers that differ, the largest logit difference of the prefills) over
    the first six questions of each of ``frames``."""
    mllm, tokenizer, _ = load_mllm(checkpoint)
    rt = MLLMRuntime(folder)
    compared = differ = 0
    worst = 0.0
    for i in frames:
        beam = encode_frame(mllm, reader, i)
        scene = runtime_scene(rt, reader, i)
        for qa in reader.meta[i]["qa"][:6]:
            q = qa["question"]
            ref = generate(mllm, beam, q, tokenizer, Sampling(tokens))
            gen = Generation(rt, scene, q, Sampling(tokens))
            list(gen)
            compared += 1
            differ += (gen.answer.tokens, gen.answer.text) != (ref["tokens"], ref["text"])
            with torch.no_grad():
                prompt = mllm.lm.get_input_embeddings()(torch.tensor([rt.prompt_ids(q)]))
                seq = torch.cat([mllm.prefix(beam, question_tags([q])), prompt], 1)
                want = mllm.lm(inputs_embeds=seq).logits[0, -1].numpy()
            got, _ = rt.decode(rt.prefill_embeds(scene, q, rt.prompt_ids(q)), rt.empty_cache())
            worst = max(worst, float(np.abs(got - want).max()))
    return compared, differ, worst


def test_the_export_checks_itself_and_lists_its_files(mllm_repo):
    gen = json.loads((mllm_repo / "mllm" / "mllm" / "generation.json").read_text())
    assert gen["parity"]["greedy_differ"] == 0 and gen["parity"]["greedy_answers"] >= 8
    assert gen["parity"]["max_logit_diff"] <= LOGIT_TOL
    manifest = json.loads((mllm_repo / "mllm" / "manifest.json").read_text())
    assert {f"mllm/{k}" for k in gen["files"]} <= set(manifest["files"])
    assert manifest["mllm_version"] == gen["version"]


def test_greedy_answers_match_pytorch_on_val_frames(mllm_repo, mllm_run, make_world):
    reader = WorldReader(make_world("val", 30), "val")
    fused = [i for i in range(len(reader)) if reader.prev_index[i] >= 0][:3]
    compared, differ, worst = compare(mllm_run, mllm_repo / "mllm", reader, [0, *fused], tokens=16)
    assert compared >= 12 and differ == 0 and worst <= LOGIT_TOL


def test_a_tampered_graph_is_refused(mllm_repo, tmp_path):
    import shutil

    copy = tmp_path / "mllm"
    shutil.copytree(mllm_repo / "mllm", copy)
    with open(copy / "mllm" / "decoder.onnx", "r+b") as f:
        f.seek(200)
        f.write(b"\0\0\0\0")
    with pytest.raises(MLLMLoadError, match="sha256"):
        MLLMRuntime(copy)
    (copy / "mllm" / "generation.json").unlink()
    with pytest.raises(MLLMLoadError, match="export.mllm"):
        MLLMRuntime(copy)


def test_the_shipped_mllm_answers_as_pytorch_does(make_world):
    """The committed graphs against the committed checkpoint, on frames at its 96x160."""
    reader = WorldReader(make_world("val", 20, size="96x160"), "val")
    fused = next(i for i in range(len(reader)) if reader.prev_index[i] >= 0)
    torch.set_num_threads(1)
    compared, differ, worst = compare(SHIPPED / "checkpoint.pt", SHIPPED, reader, [0, fused], tokens=24)
    assert compared >= 6 and differ == 0 and worst <= LOGIT_TOL


def test_the_decoder_takes_a_prefill_and_steps_alike(mllm_repo):
    """Prefill of n positions at once = n single steps: the KV cache is exact."""
    rt = MLLMRuntime(mllm_repo / "mllm")
    x = np.random.default_rng(0).standard_normal((1, 7, rt.embeddings.shape[1])).astype(np.float32)
    whole, _ = rt.decode(x, rt.empty_cache())
    cache = rt.empty_cache()
    for t in range(7):
        last, cache = rt.decode(x[:, t : t + 1], cache)
    assert cache.length == 7 and np.abs(last - whole).max() < 1e-4
