"""A command line that argparse refuses: exit 2 and a one-line message naming the option."""

import pytest

from facebooth.cli._main import main


def usage_error(capsys, argv) -> str:
    """Run ``facebooth argv``; assert argparse's usage error (exit 2) and return its text."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err
