"""The hostile corpus (``tests/hostile/corpus.py``): every case ends with a one-line
ValueError/OSError naming what was wrong, or a correct result, within the bounds."""

import re
import signal
import time
from pathlib import Path

import pytest

from tests.hostile.corpus import ACCEPTED, all_cases

CASES = all_cases()
MEMORY_BOUND = 1 << 30  # bytes of peak resident memory a case may add
TIME_BOUND_S = 5.0  # seconds a case may take to load (building it is not counted)


def _peak_rss() -> int | None:
    """Peak resident memory (bytes) since the last :func:`_reset_peak`; None off Linux."""
    try:
        text = Path("/proc/self/status").read_text()
    except OSError:
        return None
    found = re.search(r"VmHWM:\s+(\d+) kB", text)
    return int(found.group(1)) * 1024 if found else None


def _rss() -> int:
    found = re.search(r"VmRSS:\s+(\d+) kB", Path("/proc/self/status").read_text())
    return int(found.group(1)) * 1024


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    except OSError:
        return False
    return True


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang


def test_corpus_is_large_and_names_are_unique():
    names = [c.name for c in CASES]
    assert len(names) == len(set(names))
    assert len(CASES) >= 100


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile_case(case, tmp_path):
    run = case.build(tmp_path)
    measured = _reset_peak()
    before = _rss() if measured else 0
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(TIME_BOUND_S * 4))  # a hang fails the test instead of stopping the suite
    start = time.perf_counter()
    try:
        try:
            result = run()
            error = None
        except (ValueError, OSError, *case.errors) as exc:
            error = exc
    except _Hang:
        pytest.fail(f"{case.name}: still running after {TIME_BOUND_S * 4:.0f} s")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    elapsed = time.perf_counter() - start
    if measured:
        assert _peak_rss() - before < MEMORY_BOUND, f"{case.name}: memory bound exceeded"
    assert elapsed < TIME_BOUND_S, f"{case.name}: took {elapsed:.1f} s"
    if case.expect == ACCEPTED:
        assert error is None, f"{case.name}: refused: {error}"
        assert case.check(result)
        return
    assert error is not None, f"{case.name}: accepted, should be refused"
    message = str(error)
    assert message and "\n" not in message, f"{case.name}: not a one-line message: {message!r}"
    assert len(message) < 600, f"{case.name}: message of {len(message)} characters"
    assert re.search(case.match, message), f"{case.name}: {message!r} !~ {case.match!r}"


URL_CASES = [c for c in CASES if c.group == "urls" and c.expect != ACCEPTED]


@pytest.mark.parametrize("case", URL_CASES, ids=[c.name for c in URL_CASES])
def test_hostile_url_on_the_command_line(case, tmp_path, capsys, monkeypatch):
    """``facebooth gallery list --db URL``: exit 1 or 2, one stderr line, no password."""
    from facebooth.cli._main import main
    from tests.hostile.corpus_urls import SECRET, url_of

    url = url_of(case, tmp_path)
    monkeypatch.chdir(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    code = main(["gallery", "list", "--db", url])
    err = capsys.readouterr().err
    assert code in (1, 2), f"{case.name}: exit {code}"
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert SECRET not in err
    assert sorted(tmp_path.rglob("*")) == before
