"""Frames in: frame sets, rigs, on-disk formats, capture processing, the synthetic booth."""

__all__: list[str] = []
