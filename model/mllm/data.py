"""QA sequences for the MLLM: one question-answer pair of one frame a sample, over that frame's
cached BEAM tokens (``model.mllm.cache``), with the frame's command and expert future for the
LLM planning head.

A sequence after the scene prefix is ``Question: {q}\\nAnswer: {a}<eos>``; ``answer_mask`` marks
the answer's tokens and the EOS, the only ones that carry the language loss.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from model.mllm.cache import BeamCache
from model.mllm.grounding import tag_targets
from model.mllm.prompt import answer_text, prompt_text, question_row, question_tag
from model.world.reader import WorldReader


def qa_pairs(reader: WorldReader) -> list[tuple[int, dict]]:
    """Every (frame, QA pair) of a split, in order."""
    return [(i, qa) for i, m in enumerate(reader.meta) for qa in m["qa"]]


def encode_pair(tokenizer, question: str, answer: str, max_len: int) -> tuple[list[int], list[int]]:
    """Token ids of prompt + answer + EOS and the answer mask, cut to ``max_len``."""
    prompt = tokenizer.encode(prompt_text(question), add_special_tokens=False)
    answer = tokenizer.encode(answer_text(answer), add_special_tokens=False) + [tokenizer.eos_token_id]
    ids = (prompt + answer)[:max_len]
    mask = ([0] * len(prompt) + [1] * len(answer))[:max_len]
    return ids, mask


class QADataset(Dataset):
    def __init__(self, reader: WorldReader, cache: BeamCache, tokenizer, max_text: int):
        if len(cache) != len(reader):
            raise ValueError(f"the BEAM cache holds {len(cache)} frames, the split {len(reader)}")
        self.reader, self.cache = reader, cache
        self.pairs = qa_pairs(reader)
        enc = [encode_pair(tokenizer, qa["question"], qa["answer"], max_text) for _, qa in self.pairs]
        self.ids = [np.asarray(e[0], np.int64) for e in enc]
        self.masks = [np.asarray(e[1], np.int64) for e in enc]
        tags = [question_tag(qa["question"]) for _, qa in self.pairs]
        self.tags = np.asarray(tags, np.float32).reshape(-1, 4)  # [pairs, 4]
        self.rows = [question_row(qa["question"]) for _, qa in self.pairs]  # the tagged agent, or -1

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        i, _ = self.pairs[k]
        lab = self.reader.labels(i)
        cls, state, state_mask = tag_targets(lab, self.rows[k])
        return {
            "beam": self.cache[i],
            "input_ids": torch.from_numpy(self.ids[k]),
            "answer_mask": torch.from_numpy(self.masks[k]),
            "tag": torch.from_numpy(self.tags[k]),
            "tag_cls": torch.tensor(cls),
            "tag_state": torch.from_numpy(state),
            "tag_state_mask": torch.from_numpy(state_mask),
            "command": torch.tensor(int(lab["command"])),
            "ego_future": torch.from_numpy(np.asarray(lab["ego_future"], np.float32)),
            "ego_future_mask": torch.from_numpy(np.asarray(lab["ego_future_mask"], bool)),
            "index": torch.tensor(k),
        }


def make_collate(pad_id: int):
    """Right-pad the text to the batch's longest; stack everything else."""

    def collate(samples: list[dict]) -> dict:
        t = max(len(s["input_ids"]) for s in samples)
        ids = torch.full((len(samples), t), pad_id, dtype=torch.long)
        attn = torch.zeros((len(samples), t), dtype=torch.long)
        ans = torch.zeros((len(samples), t), dtype=torch.long)
        for j, s in enumerate(samples):
            n = len(s["input_ids"])
            ids[j, :n], attn[j, :n], ans[j, :n] = s["input_ids"], 1, s["answer_mask"]
        out = {"input_ids": ids, "attention_mask": attn, "answer_mask": ans}
        out["beam"] = {k: torch.stack([s["beam"][k] for s in samples]) for k in samples[0]["beam"]}
        for k in samples[0].keys() - {"beam", "input_ids", "answer_mask"}:  # command, ego_future, tag, ...
            out[k] = torch.stack([s[k] for s in samples])
        return out

    return collate
