"""``facebooth eval``: evaluations on ground truth and labelled galleries."""

from facebooth.evaluate._dispatch import register

__all__ = ["register"]
