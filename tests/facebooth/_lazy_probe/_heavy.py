"""The module that the probe package loads on first use."""

CONSTANT = 1


def function() -> str:
    return "heavy"
