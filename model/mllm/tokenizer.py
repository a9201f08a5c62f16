"""The MLLM's tokenizer: byte-level BPE trained with ``tokenizers`` on the training split's text.

Digits are single tokens (so numbers, distances and DriveLM tags ``<c3,CAM_FRONT,812.4,455.0>``
are spelt digit by digit and decode back exactly: byte-level BPE is lossless). Saved as a
standard ``tokenizer.json`` (with ``tokenizer_config.json``) that
``transformers.PreTrainedTokenizerFast`` loads. A pretrained LM brings its own tokenizer
(``load_tokenizer`` of its folder or GGUF file).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast

from model.mllm.prompt import BOS, EOS, PAD, prompt_text
from model.world.classes import COMMANDS


def train_tokenizer(texts: Iterable[str], vocab_size: int = 1024) -> PreTrainedTokenizerFast:
    """Byte-level BPE over ``texts`` (the training split's questions and answers); the prompt
    words and driving commands are added to the corpus so they always have their own merges."""
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.Digits(individual_digits=True), pre_tokenizers.ByteLevel(add_prefix_space=False)]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=[PAD, BOS, EOS],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    extra = [prompt_text(""), *(f"command: {c}" for c in COMMANDS)]
    tok.train_from_iterator(iter([*extra, *texts]), trainer=trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=PAD, bos_token=BOS, eos_token=EOS)


def load_tokenizer(path: str | Path) -> PreTrainedTokenizerFast:
    """A folder holding ``tokenizer.json`` (ours, or a Hugging Face LM's), a GGUF file, or ``smollm2``."""
    from transformers import AutoTokenizer

    from model.mllm.lm import converted, resolve

    path = resolve(path)
    tok = AutoTokenizer.from_pretrained(str(converted(path) if path.suffix == ".gguf" else path))
    if tok.pad_token is None:  # many causal LMs ship without one; padding is masked anyway
        tok.pad_token = tok.eos_token
    return tok
