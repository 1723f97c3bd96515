"""``facebooth bench``: benchmarks, and what the research commands share (the benchmark
environment, synthetic populations through the booth's pipeline)."""

from facebooth.bench._dispatch import register

__all__ = ["register"]
