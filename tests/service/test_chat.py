"""/v1/chat/completions driven by the official ``openai`` client against a real uvicorn server:
the same answer as /ask, streamed and not, usage, and its errors in OpenAI's shape."""

import base64

import httpx
import openai
import pytest

from model.world.camera import CAMERAS

from .test_ask import QUESTION, ask


@pytest.fixture(scope="module")
def client(ask_server):
    return openai.OpenAI(base_url=f"{ask_server.url}/v1", api_key="unused", max_retries=0, timeout=30)


def message(frame: dict[str, bytes], text: str = QUESTION) -> list[dict]:
    images = [{"type": "image_url", "image_url": {"url": "data:image/jpeg;base64," + base64.b64encode(
        frame[cam]).decode()}} for cam in CAMERAS]  # fmt: skip
    return [{"role": "system", "content": "You drive."},
            {"role": "user", "content": [{"type": "text", "text": text}, *images]}]  # fmt: skip


def test_a_chat_completion_is_the_ask_answer(client, ask_server, scene_jpegs):
    r = client.chat.completions.create(model="mllm", messages=message(scene_jpegs[0]), max_tokens=8)
    same = ask(ask_server.url, scene_jpegs[0], {"question": QUESTION, "max_new_tokens": 8}).json()
    assert r.object == "chat.completion" and r.choices[0].message.role == "assistant"
    assert (
        r.choices[0].message.content == same["text"] and r.choices[0].finish_reason == same["finish_reason"]
    )
    assert r.usage.prompt_tokens == same["usage"]["prompt_tokens"]
    assert r.usage.completion_tokens == same["usage"]["completion_tokens"]
    assert [m.id for m in client.models.list()] == ["tiny", "mllm"]


def test_a_streamed_completion_has_chunks_usage_and_done(client, scene_jpegs):
    whole = client.chat.completions.create(model="mllm", messages=message(scene_jpegs[1]), max_tokens=10)
    stream = client.chat.completions.create(model="mllm", messages=message(scene_jpegs[1]), max_tokens=10,
                                            stream=True, stream_options={"include_usage": True})  # fmt: skip
    chunks = list(stream)  # the client stops at [DONE]
    assert all(c.object == "chat.completion.chunk" for c in chunks)
    assert chunks[0].choices[0].delta.role == "assistant"
    text = "".join(c.choices[0].delta.content or "" for c in chunks if c.choices)
    finish = [c.choices[0].finish_reason for c in chunks if c.choices and c.choices[0].finish_reason]
    assert text == whole.choices[0].message.content and finish == [whole.choices[0].finish_reason]
    assert chunks[-1].choices == [] and chunks[-1].usage.completion_tokens == whole.usage.completion_tokens


def test_sampling_with_a_seed_repeats(client, scene_jpegs):
    kw = {"model": "mllm", "messages": message(scene_jpegs[2]), "max_tokens": 12, "temperature": 1.0,
          "top_p": 0.95, "seed": 3}  # fmt: skip
    assert client.chat.completions.create(**kw).choices[0].message.content == \
        client.chat.completions.create(**kw).choices[0].message.content  # fmt: skip


ERRORS = [
    ("unknown model", {"model": "gpt-4o"}, 404, "model_not_found"),
    ("over the bound", {"max_tokens": 49}, 422, "max_new_tokens"),
    ("unknown field", {"extra_body": {"beam_width": 2}}, 422, "bad_body"),
    ("two answers", {"n": 2}, 422, "bad_body"),
]


@pytest.mark.parametrize(("case", "kw", "code", "reason"), ERRORS, ids=[e[0] for e in ERRORS])
def test_errors_come_in_openai_shape(client, scene_jpegs, case, kw, code, reason):
    args = {"model": "mllm", "messages": message(scene_jpegs[0]), "max_tokens": 4} | kw
    with pytest.raises(openai.APIStatusError) as err:
        client.chat.completions.create(**args)
    assert err.value.status_code == code and err.value.body["code"] == reason, err.value.body
    assert client.chat.completions.create(model="mllm", messages=message(scene_jpegs[0]), max_tokens=2)


def test_bad_messages_and_images_get_a_reason(ask_server, scene_jpegs):
    url = f"{ask_server.url}/v1/chat/completions"
    msgs = message(scene_jpegs[0])
    cases = [
        ([msgs[0]], "bad_messages"),  # no user message last
        ([{"role": "user", "content": msgs[1]["content"][:4]}], "missing_camera"),  # three images
        (
            [
                {
                    "role": "user",
                    "content": [
                        msgs[1]["content"][0],
                        *[{"type": "image_url", "image_url": {"url": "https://example.com/cam.jpg"}}] * 6,
                    ],
                }
            ],
            "bad_image",
        ),  # a URL to fetch  # fmt: skip
        ([{"role": "user", "content": "What is ahead?"}], "frames_or_frame_ref"),  # no images, no frame_ref
        (
            [{"role": "user", "content": [{"type": "text", "text": "x" * 301}, *msgs[1]["content"][1:]]}],
            "question_too_long",
        ),  # fmt: skip
    ]
    for messages, reason in cases:
        r = httpx.post(url, json={"model": "mllm", "messages": messages}, timeout=30)
        assert r.status_code == 422 and r.json()["error"]["code"] == reason, (reason, r.text)
        assert r.json()["error"]["message"]
