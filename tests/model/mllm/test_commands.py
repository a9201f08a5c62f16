"""The MLLM's commands end to end on the small world: ship, evaluate_vqa, ask, bench."""

import json

import pytest

from model.ask import main as ask
from model.evaluate_vqa import gains
from model.evaluate_vqa import main as evaluate_vqa
from model.mllm.bench import main as bench
from model.mllm.checkpoint import load_mllm
from model.mllm.ship import main as ship


@pytest.fixture(scope="module")
def shipped(mllm_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("shipped")
    assert ship(["--checkpoint", str(mllm_run), "--out", str(out)]) == 0
    return out


def test_ship_writes_a_self_contained_folder(shipped, mllm_run):
    manifest = json.loads((shipped / "manifest.json").read_text())
    assert set(manifest["files"]) == {
        "checkpoint.pt",
        "config.json",
        "tokenizer.json",
        "tokenizer_config.json",
    }
    assert manifest["encoder"]["sha256"] and "--init-from" in manifest["training_command"]
    a, tok_a, _ = load_mllm(mllm_run)
    b, tok_b, state = load_mllm(shipped / "checkpoint.pt")
    assert "optimizer" not in state
    assert tok_a.get_vocab() == tok_b.get_vocab()
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert x.equal(y), k


def test_evaluate_vqa_reports_every_method_and_the_plans(shipped, mllm_world, encoder_ckpt, tmp_path):
    out = tmp_path / "eval.json"
    args = ["--checkpoint", str(shipped / "checkpoint.pt"), "--data", str(mllm_world), "--split", "train",
            "--encoder", str(encoder_ckpt), "--every", "4", "--max-new-tokens", "4",
            "--json", str(out)]  # fmt: skip
    assert evaluate_vqa(args) == 0
    report = json.loads(out.read_text())
    assert set(report["vqa"]) == {"mllm", "blind", "majority"}
    assert set(report["gain"]["scene_categories"]) == {"blind", "majority"}
    closed = report["closed"]  # one entry per closed pair, in parallel lists, that the gains come from
    assert len({len(v) for v in closed.values()}) == 1 and set(closed["mllm"]) <= {0, 1}
    assert gains(closed) == report["gain"]
    rows = report["plans"]["train"]["standard"]
    assert {"constant velocity", "tiny (stage 1)", "mllm_tiny LLM head"} <= set(rows)

    # make results puts it beside the planners: the headline view, and the full one with each template
    from pathlib import Path

    from model.results import render

    art = tmp_path / "artifacts"
    (art / "tiny").mkdir(parents=True)
    (art / "mllm_tiny").mkdir()
    shipped_eval = Path(__file__).resolve().parents[3] / "artifacts" / "tiny" / "eval.json"
    (art / "tiny" / "eval.json").write_text(shipped_eval.read_text())
    (art / "mllm_tiny" / "eval_vqa.json").write_text(out.read_text())
    headline, full = render(art, headline=True), render(art)
    for text in (headline, full):
        assert "MLLM, VQA" in text and "| perception | mllm |" in text and "| mllm_tiny LLM head |" in text
    assert "| template |" in full and "| template |" not in headline


def test_evaluate_vqa_refuses_a_missing_encoder(shipped, mllm_world, tmp_path, capsys):
    args = ["--checkpoint", str(shipped / "checkpoint.pt"), "--data", str(mllm_world), "--split", "train",
            "--encoder", str(tmp_path / "missing.pt")]  # fmt: skip
    assert evaluate_vqa(args) == 2
    assert "encoder" in capsys.readouterr().err


def test_ask_answers_and_refuses_bad_input(shipped, mllm_world, capsys):
    base = ["--checkpoint", str(shipped / "checkpoint.pt"), "--data", str(mllm_world), "--split", "train"]
    assert (
        ask([*base, "--index", "3", "--question", "Is the ego vehicle reversing?", "--max-new-tokens", "3"])
        == 0
    )
    out = capsys.readouterr().out
    assert "Q: Is the ego vehicle reversing?" in out and "LLM planning head" in out
    assert ask([*base, "--index", "999"]) == 2
    assert ask([*base, "--index", "1", "--top-p", "0"]) == 2


def test_bench_prints_a_table(shipped, capsys):
    assert (
        bench(
            ["--checkpoint", str(shipped / "checkpoint.pt"), "--tokens", "4", "--runs", "1", "--threads", "1"]
        )
        == 0
    )
    assert "tokens/s" in capsys.readouterr().out
