"""The MLLM branch of DiMA (paper §3.2-3.4): Q-former adapters over the scene encoder's BEAM
tokens, a causal language model from ``transformers`` fed ``[scene tokens; prompt]`` as
``inputs_embeds``, and heads on its hidden states (language, ego planning).

Read in this order: ``config`` (what an MLLM is), ``tokenizer``, ``qformer``, ``lm``, ``model``
(the network, top to bottom), ``criterion`` (its losses), ``data`` (QA sequences over cached
BEAM tokens), ``generate`` (KV-cache decoding), ``answers`` and ``metrics`` (VQA scoring).
"""
