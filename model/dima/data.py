"""Stage 2's samples: a world keyframe as stage 1 reads it (images, the previous keyframe, labels)
plus what the MLLM's tasks need: one of its QA pairs, tokenised; the BEV tokens of the next two
keyframes (future prediction, read from a BEAM cache); and one scene edit by the rules of
``model.world.editing`` with its QA.

Which QA pair and which edit a sample gets is drawn from (seed, epoch, index), so a resumed run
sees what the stopped one would have.
"""

from __future__ import annotations

import numpy as np
import torch

from model.data import WorldDataset
from model.mllm.cache import BeamCache
from model.mllm.data import encode_pair
from model.mllm.prompt import question_tag
from model.world.editing import edit_scene

EDIT_LABELS = ("ego_future", "ego_future_mask", "agent_boxes", "agent_cls", "agent_mask")
TEXT_FIELDS = (
    ("input_ids", "attention_mask", "answer_mask"),
    ("edit_ids", "edit_attention_mask", "edit_answer_mask"),
)


class DiMADataset(WorldDataset):
    def __init__(self, root: str, split: str, tokenizer, max_text: int, cache: BeamCache | None = None,
                 seed: int = 0, mllm: bool = True, edits: bool = True):  # fmt: skip
        """``mllm`` False (the control): stage 1's samples alone; ``edits`` False: no scene edits."""
        super().__init__(root, split)
        if cache is not None and len(cache) != len(self.reader):
            raise ValueError(f"the BEAM cache holds {len(cache)} frames, the split {len(self.reader)}")
        self.tokenizer, self.max_text, self.cache, self.seed = tokenizer, max_text, cache, seed
        self.mllm, self.edits = mllm, edits and mllm
        self.epoch = 0  # set by the trainer before each epoch's loader

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        out = super().__getitem__(i)
        if not self.mllm:
            return out
        rng = np.random.default_rng((self.seed, self.epoch, i))
        qa_list = self.reader.meta[i]["qa"]
        qa = qa_list[int(rng.integers(len(qa_list)))]
        ids, mask = encode_pair(self.tokenizer, qa["question"], qa["answer"], self.max_text)
        out["input_ids"], out["answer_mask"] = torch.tensor(ids), torch.tensor(mask)
        out["tag"] = torch.tensor(question_tag(qa["question"]), dtype=torch.float32).reshape(4)
        if self.cache is not None:
            out |= self.future(i)
        if self.edits:
            out |= self.edit({k: out[k].numpy() for k in EDIT_LABELS}, rng)
        return out

    def future(self, i: int) -> dict[str, torch.Tensor]:
        """future_bev [2, N, C]: the cached BEV tokens at t+1 and t+2 (zeros past the scene's end),
        future_mask [2]: which exist."""
        nxt = self.reader.next_index
        j1 = int(nxt[i])
        j2 = int(nxt[j1]) if j1 >= 0 else -1
        zeros = torch.zeros_like(self.cache[i]["bev"])
        bev = [self.cache[j]["bev"] if j >= 0 else zeros for j in (j1, j2)]
        return {"future_bev": torch.stack(bev), "future_mask": torch.tensor([float(j1 >= 0), float(j2 >= 0)])}

    def edit(self, labels: dict, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """One edit's fields; has_edit 0 (and empty text) where no rule applies to the frame."""
        e = edit_scene(labels, rng)
        if e is None:
            return {"has_edit": torch.tensor(0.0), "edit_kind": torch.tensor(0),
                    "edit_box": torch.zeros(7), "edit_cls": torch.tensor(0),
                    "edit_future": torch.from_numpy(labels["ego_future"].astype(np.float32)),
                    "edit_ids": torch.tensor([self.tokenizer.eos_token_id]),
                    "edit_answer_mask": torch.tensor([0])}  # fmt: skip
        ids, mask = encode_pair(self.tokenizer, e.question, e.answer, self.max_text)
        return {"has_edit": torch.tensor(1.0), "edit_kind": torch.tensor(e.kind),
                "edit_box": torch.from_numpy(e.box), "edit_cls": torch.tensor(e.cls),
                "edit_future": torch.from_numpy(e.ego_future),
                "edit_ids": torch.tensor(ids), "edit_answer_mask": torch.tensor(mask)}  # fmt: skip


def make_collate(pad_id: int):
    """Right-pad both texts (the QA pair's, the edit's) to the batch's longest; stack the rest."""

    def collate(samples: list[dict]) -> dict:
        out = {}
        for ids_key, attn_key, ans_key in (f for f in TEXT_FIELDS if f[0] in samples[0]):
            t = max(len(s[ids_key]) for s in samples)
            ids = torch.full((len(samples), t), pad_id, dtype=torch.long)
            attn = torch.zeros((len(samples), t), dtype=torch.long)
            ans = torch.zeros((len(samples), t), dtype=torch.long)
            for j, s in enumerate(samples):
                n = len(s[ids_key])
                ids[j, :n], attn[j, :n], ans[j, :n] = s[ids_key], 1, s[ans_key]
            out |= {ids_key: ids, attn_key: attn, ans_key: ans}
        texts = {k for keys in TEXT_FIELDS for k in keys}
        return out | {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k not in texts}

    return collate
