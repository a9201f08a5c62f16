"""The token loop of /ask (``service.mllm.generation``) on the few-step MLLM's graphs: streamed
pieces always join to the final answer, stop strings end it as ``model.mllm.generate`` does, a
cancelled generation stops at once, and a seed repeats a sampled answer."""

import numpy as np
import pytest

from model.mllm.sampling import Sampling
from model.world.camera import CameraRig
from service.mllm.generation import Generation
from service.mllm.runtime import MLLMRuntime

QUESTION = "What is the class of <c1,CAM_FRONT,800.0,500.0>?"


@pytest.fixture(scope="module")
def rt(mllm_repo):
    return MLLMRuntime(mllm_repo / "mllm")


@pytest.fixture(scope="module")
def scene(rt):
    h, w = rt.image_size
    images = np.random.default_rng(0).integers(0, 256, (6, h, w, 3), dtype=np.uint8)
    return rt.scene(images, CameraRig.build(h, w).ego2img, 2, None)[0]


def run(rt, scene, s: Sampling, **kw) -> tuple[list[str], Generation]:
    gen = Generation(rt, scene, QUESTION, s, **kw)
    return list(gen), gen


def test_pieces_join_to_the_answer(rt, scene):
    pieces, gen = run(rt, scene, Sampling(24, ignore_eos=True))
    assert gen.answer.completion_tokens == 24 and gen.answer.finish_reason == "length"
    assert "".join(pieces) == gen.answer.text and gen.answer.text == gen.answer.text.strip()
    assert gen.answer.prompt_tokens == rt.scene_len + len(rt.prompt_ids(QUESTION))
    assert 0 < gen.answer.ttft_s <= gen.answer.total_s


def test_a_stop_string_ends_the_answer_and_is_left_out(rt, scene):
    _, whole = run(rt, scene, Sampling(24, ignore_eos=True))
    text = whole.answer.text
    assert len(text) > 4, "the few-step MLLM should say something in 24 tokens"
    stop = text[len(text) // 2 : len(text) // 2 + 2]
    pieces, gen = run(rt, scene, Sampling(24, stop=(stop,), ignore_eos=True))
    assert gen.answer.text == text[: text.index(stop)]
    assert stop not in gen.answer.text and gen.answer.finish_reason == "stop"
    assert "".join(pieces) == gen.answer.text and gen.answer.completion_tokens < 24


def test_cancelling_stops_at_the_next_token(rt, scene):
    asked = iter(range(1, 100))  # the loop asks after each token: the third time, the client is gone
    pieces, gen = run(rt, scene, Sampling(24, ignore_eos=True), cancelled=lambda: next(asked) >= 3)
    assert gen.answer.cancelled and gen.answer.completion_tokens == 3
    assert "".join(pieces) == gen.answer.text


def test_a_seed_repeats_a_sampled_answer(rt, scene):
    s = Sampling(16, temperature=1.0, top_p=0.9, seed=7, ignore_eos=True)
    assert run(rt, scene, s)[1].answer.tokens == run(rt, scene, s)[1].answer.tokens
    other = Sampling(16, temperature=1.0, top_p=0.9, seed=8, ignore_eos=True)
    assert run(rt, scene, s)[1].answer.tokens != run(rt, scene, other)[1].answer.tokens
