"""The MLLM tests' fixtures (a small world, a random encoder, an MLLM trained on it for a few
steps) live in tests/conftest.py: the service and export tests use them too."""

from tests.conftest import SMALL_LM

__all__ = ["SMALL_LM"]
