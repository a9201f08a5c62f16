"""The token loop of /ask: prefill the scene and the prompt once, then one decoder step a token
from the KV cache, sampled by ``model.mllm.sampling``. ``Generation`` is an iterator of text
pieces, so a server can stream them; the answer it ends with is exactly ``model.mllm.generate``'s
(same stripping, same stop strings; greedy tokens identical, tested).

Stream safety: a piece is only released once it can no longer turn out to be part of a stop
string, an unfinished UTF-8 character (byte-level BPE splits them) or trailing whitespace, so
the pieces always join to the final text.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from model.mllm.sampling import Sampling, next_token
from service.mllm.runtime import MLLMRuntime, Scene


@dataclass
class Answer:
    text: str = ""
    tokens: list[int] = field(default_factory=list)
    finish_reason: str = "length"  # "stop": EOS or a stop string; "length": max_new_tokens
    prompt_tokens: int = 0
    ttft_s: float = 0.0  # prefill and the first token
    total_s: float = 0.0
    cancelled: bool = False  # the caller stopped it (a client went away)

    @property
    def completion_tokens(self) -> int:
        return len(self.tokens)


class Generation:
    """``for piece in Generation(...)``: text pieces as they become final; ``.answer`` after."""

    def __init__(
        self,
        runtime: MLLMRuntime,
        scene: Scene,
        question: str,
        s: Sampling,
        cancelled: Callable[[], bool] = lambda: False,
        on_first: Callable[[], None] | None = None,
    ):
        self.runtime, self.scene, self.question, self.s = runtime, scene, question, s
        self.cancelled, self.on_first = cancelled, on_first
        self.ids = runtime.prompt_ids(question)
        self.answer = Answer(prompt_tokens=len(self.ids) + runtime.scene_len)
        self._sent = 0  # characters of the answer released so far

    def __iter__(self) -> Iterator[str]:
        rt, s, a = self.runtime, self.s, self.answer
        t0 = time.perf_counter()
        rng = np.random.default_rng(s.seed)
        logits, cache = rt.decode(rt.prefill_embeds(self.scene, self.question, self.ids), rt.empty_cache())
        text = ""
        for _ in range(s.max_new_tokens):
            tok = next_token(logits, s, rng)
            if not a.tokens:
                a.ttft_s = time.perf_counter() - t0
                if self.on_first is not None:
                    self.on_first()
            if tok == rt.eos_id and not s.ignore_eos:
                a.finish_reason = "stop"
                break
            a.tokens.append(tok)
            text = rt.tokenizer.decode(a.tokens, skip_special_tokens=False)
            if any(x in text for x in s.stop):
                a.finish_reason = "stop"
                break
            if piece := self._release(text, final=False):
                yield piece
            if self.cancelled():
                a.cancelled = True
                break
            if len(a.tokens) < s.max_new_tokens:  # no step for a token that will not be read
                logits, cache = rt.decode(rt.embed([tok]), cache)
        if piece := self._release(text, final=True):
            yield piece
        a.total_s = time.perf_counter() - t0
        if not a.tokens and a.ttft_s == 0.0:
            a.ttft_s = a.total_s

    def _release(self, text: str, final: bool) -> str:
        """What of ``text`` (the decoded tokens so far) can be sent now, past what was sent."""
        done = text.strip()
        for x in self.s.stop:  # a stop string ends the answer and is not part of it
            if x in done:
                done = done[: done.index(x)]
        if final:
            self.answer.text = done
            end = len(done)
        else:
            held = max((len(x) for x in self.s.stop), default=1) - 1  # could still become a stop string
            end = min(len(done), len(text.lstrip()) - held)
            while end > self._sent and done[end - 1] == "\ufffd":  # an unfinished UTF-8 character
                end -= 1
        piece = done[self._sent : end] if end > self._sent else ""
        self._sent += len(piece)
        return piece
