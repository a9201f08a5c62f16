import numpy as np

from model.mllm.tokenizer import train_tokenizer
from model.world.dataset import SceneRenderer, scene_plan
from model.world.qa import make_qa
from model.world.qa_templates import GENERATORS
from model.world.reader import WorldReader
from model.world.scenes import simulate_scene


def test_every_templates_answers_round_trip(mllm_world):
    reader = WorldReader(mllm_world, "train")
    texts = [t for m in reader.meta for qa in m["qa"] for t in (qa["question"], qa["answer"])]
    tok = train_tokenizer(texts, vocab_size=400)
    # fresh QA from other scenes, many draws, so every template is exercised (not the training text)
    seen, pairs = set(), []
    for seed in range(3):
        scenario, scene_seed = scene_plan("val", seed, 0)
        for sample in SceneRenderer((32, 48)).samples(simulate_scene(scenario, scene_seed))[::3]:
            for k in range(6):
                for qa in make_qa(sample, np.random.default_rng(k)):
                    seen.add(qa["template"])
                    pairs.append(qa)
    every = {g.__name__ for gens in GENERATORS.values() for g in gens}
    assert len(seen) >= len(every) - 2, every - seen  # the risk templates need a tagged agent at risk
    for qa in pairs:
        for text in (qa["question"], qa["answer"]):
            assert tok.decode(tok.encode(text, add_special_tokens=False)) == text


def test_digits_are_single_tokens_and_tags_stay_readable():
    tok = train_tokenizer(["<c12,CAM_BACK_LEFT,1533.8,407.2> is a car about 12 m away."] * 20, vocab_size=300)
    tag = "<c7,CAM_FRONT,912.5,455.0>"
    ids = tok.encode(tag, add_special_tokens=False)
    pieces = tok.convert_ids_to_tokens(ids)
    assert all(len(p) == 1 for p in pieces if any(c.isdigit() for c in p))
    assert tok.decode(ids) == tag


def test_saved_tokenizer_loads_as_pretrained_tokenizer_fast(tmp_path):
    from transformers import PreTrainedTokenizerFast

    tok = train_tokenizer(["Is the ego vehicle reversing?", "No, it is not reversing."], vocab_size=300)
    tok.save_pretrained(tmp_path)
    assert (tmp_path / "tokenizer.json").exists()
    again = PreTrainedTokenizerFast(tokenizer_file=str(tmp_path / "tokenizer.json"))
    text = "No, it is not reversing; 3 m."
    assert again.decode(again.encode(text)) == text
