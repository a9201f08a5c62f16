"""model.train_mllm end to end on the small world: resume is exact, the LoRA path trains only the
adapters (and the Q-formers and heads), and the CLI refuses what it cannot use."""

from dataclasses import replace

import torch
from transformers import LlamaConfig, LlamaForCausalLM

from model.checkpoint import save_checkpoint
from model.config import BASE
from model.mllm.cache import sha256
from model.mllm.checkpoint import load_mllm
from model.mllm.ship import ship
from model.mllm.tokenizer import train_tokenizer
from model.planner import Planner
from model.train_mllm import main

from .conftest import SMALL_LM


def _args(world, encoder, out, *extra):
    return ["--init-from", str(encoder), "--data", str(world), "--out", str(out), "--batch-size", "4",
            "--workers", "0", *extra]  # fmt: skip


def test_resume_reproduces_the_next_steps(mllm_world, encoder_ckpt, tmp_path):
    assert main(_args(mllm_world, encoder_ckpt, tmp_path / "straight", "--steps", "4", *SMALL_LM)) == 0
    split = tmp_path / "split"
    assert main(_args(mllm_world, encoder_ckpt, split, "--steps", "4", "--stop-at", "2", *SMALL_LM)) == 0
    assert main(_args(mllm_world, encoder_ckpt, split, "--steps", "4", "--resume", *SMALL_LM)) == 0
    a, _, sa = load_mllm(tmp_path / "straight" / "checkpoint.pt")
    b, _, sb = load_mllm(split / "checkpoint.pt")
    assert sa["step"] == sb["step"] == 4
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        torch.testing.assert_close(x, y, msg=name)
    assert (split / "tokenizer" / "tokenizer.json").exists()
    assert sa["encoder"]["sha256"] and sa["encoder"]["version"].startswith("tiny-step1-")


def test_lora_path_trains_only_the_adapters(mllm_world, encoder_ckpt, tmp_path):
    lm_dir = tmp_path / "tiny_llama"
    tok = train_tokenizer(["Is the ego vehicle reversing? No, it is driving slowly."] * 10, vocab_size=300)
    tok.save_pretrained(lm_dir)
    ids = {f"{k}_token_id": getattr(tok, f"{k}_token_id") for k in ("bos", "eos", "pad")}
    sizes = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2}
    cfg = LlamaConfig(vocab_size=len(tok), num_key_value_heads=2, max_position_embeddings=256, **sizes, **ids)
    torch.manual_seed(0)
    LlamaForCausalLM(cfg).save_pretrained(lm_dir)
    base = LlamaForCausalLM.from_pretrained(lm_dir).state_dict()
    out = tmp_path / "lora"
    assert (
        main(_args(mllm_world, encoder_ckpt, out, "--steps", "3", "--lm", str(lm_dir), "--lr", "1e-2")) == 0
    )
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    lm_keys = [k for k in state["model"] if k.startswith("lm.")]
    assert lm_keys and all("lora_" in k for k in lm_keys)  # the base LM is not copied
    assert any("lora_B" in k and state["model"][k].abs().sum() > 0 for k in lm_keys)  # B starts at zero
    model, _, _ = load_mllm(out / "checkpoint.pt")
    trainable = {n for n, p in model.named_parameters() if p.requires_grad and n.startswith("lm.")}
    assert trainable and all("lora_" in n for n in trainable)
    merged = {k.replace("base_model.model.", "").replace(".base_layer", ""): v
              for k, v in model.lm.state_dict().items() if "lora_" not in k}  # fmt: skip
    for k, v in base.items():
        torch.testing.assert_close(merged[k], v, msg=k)  # frozen: the base weights did not move


def test_init_lm_carries_the_language_side_to_a_wider_encoder(mllm_world, mllm_run, tmp_path):
    # 160-wide tokens on a 30x15 grid: Tiny's Q-formers cannot read them
    cfg = replace(BASE, image_size=(32, 48))
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "base.pt", cfg, Planner(cfg), step=1)
    out = tmp_path / "mllm_base"
    extra = ["--steps", "1", "--lr", "0", "--init-lm", str(mllm_run)]
    assert main(_args(mllm_world, tmp_path / "base.pt", out, *extra)) == 0
    donor, donor_tok, _ = load_mllm(mllm_run)
    model, tok, state = load_mllm(out / "checkpoint.pt")
    assert model.cfg.name == "mllm_base" and model.cfg.token_dim == 160 and model.cfg.bev_tokens == 450
    assert state["encoder"]["version"].startswith("base-step1-")
    assert tok.get_vocab() == donor_tok.get_vocab()
    old, new = donor.state_dict(), model.state_dict()
    carried = [k for k in new if k.startswith(("lm.", "plan_head.", "plan_token"))]
    assert carried
    for k in carried:  # a learning rate of 0: still the donor's
        torch.testing.assert_close(new[k], old[k], msg=k)
    assert new["adapter.qformers.bev.token_pos"].shape == (450, 160)
    encoder = torch.load(tmp_path / "base.pt", weights_only=False)["model"]
    for k, v in encoder.items():  # over the encoder it was given
        torch.testing.assert_close(new[f"planner.{k}"], v, msg=k)
    # the shipped manifest says where its language came from
    shipped = ship(out / "checkpoint.pt", tmp_path / "shipped")
    assert shipped["language_from"]["sha256"] == sha256(mllm_run) and "warm_start" not in shipped
    assert "--init-lm" in shipped["training_command"] and "--lm-layers" not in shipped["training_command"]


def test_refuses_missing_inputs(mllm_world, encoder_ckpt, tmp_path, capsys):
    assert main(_args(mllm_world, tmp_path / "nope.pt", tmp_path / "a")) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(_args(mllm_world, encoder_ckpt, tmp_path / "b", "--lm", str(tmp_path / "none"))) == 2
    assert "no language model" in capsys.readouterr().err
    assert main(_args(tmp_path / "empty", encoder_ckpt, tmp_path / "c")) == 2
