"""Serving the MLLM torch-free: ``runtime`` (its ONNX graphs), ``generation`` (the token loop)."""
