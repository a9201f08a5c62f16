"""Typed configuration of the MLLM branch. A checkpoint stores it as a plain dict beside the
scene encoder's own ``PlannerConfig``, so an MLLM rebuilds alone."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class LMConfig:
    """The causal decoder (a ``transformers`` Llama built from this, nothing downloaded).

    Hidden 256, 8 layers, FFN 768 (about 8M parameters) trains at well under a second a step on
    one core and generates over 100 tokens/s with its KV cache (``python -m model.mllm.bench``).
    ``pretrained``: a local Hugging Face causal-LM folder or GGUF file instead; then the sizes
    below are read from it and only LoRA adapters (``lora_r``) train.
    """

    hidden: int = 256
    layers: int = 8
    heads: int = 4
    ffn: int = 768
    max_len: int = 256
    vocab_size: int = 0  # set from the tokenizer
    pretrained: str | None = None
    lora_r: int = 8
    lora_alpha: int = 16


@dataclass(frozen=True)
class MLLMLossWeights:
    """The one place the MLLM's loss weights live; the criterion returns its losses unweighted."""

    lm_ce: float = 1.0  # next-token cross-entropy on the answer tokens
    llm_plan_l1: float = 1.0  # the LLM ego planning head, on the commanded mode
    tag_cls_ce: float = 1.0  # tag grounding (grounding.py): the tagged object's class ...
    tag_state_l1: float = 1.0  # ... and its place and motion; both only with ``tag_grounding``


@dataclass(frozen=True)
class MLLMConfig:
    name: str = "mllm_tiny"
    token_dim: int = 128  # width of the BEAM tokens (the scene encoder's dim)
    bev_tokens: int = 200  # how many of each kind the encoder gives (BEV cells, 1 ego, queries)
    agent_tokens: int = 24
    map_tokens: int = 16
    # Q-former queries per kind: the scene reaches the LM as 16 + 1 + 8 + 8 = 33 tokens
    bev_queries: int = 16
    ego_queries: int = 1
    agent_queries: int = 8  # "a fraction of the total number of agents" (paper, §4)
    map_queries: int = 8
    qformer_layers: int = 2
    qformer_heads: int = 4
    modes: int = 3
    waypoints: int = 6
    scene_drop: float = 0.1  # training: chance the scene tokens are zeroed, so "blind" is a trained prior
    tag_pointer: bool = True  # one more scene token, read where the question's tag points (pointer.py)
    tag_grounding: bool = False  # a training-only head on the pointer's token (grounding.py)
    question_queries: int = 0  # pointer queries steered by the question itself (pointer.py)
    lm: LMConfig = field(default_factory=LMConfig)
    weights: MLLMLossWeights = field(default_factory=MLLMLossWeights)

    @property
    def scene_len(self) -> int:
        """Positions before the text: BOS, the scene tokens, PLAN, and the tag pointer's tokens."""
        return 2 + self.scene_tokens + (1 + self.question_queries) * int(self.tag_pointer)

    @property
    def scene_tokens(self) -> int:
        """The Q-formers' outputs: the queries of all four kinds."""
        return self.bev_queries + self.ego_queries + self.agent_queries + self.map_queries

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MLLMConfig:
        d = dict(d)
        d.setdefault("tag_pointer", False)  # checkpoints from before the pointer have none
        d["lm"] = LMConfig(**d.get("lm", {}))
        d["weights"] = MLLMLossWeights(**d.get("weights", {}))
        return cls(**d)
