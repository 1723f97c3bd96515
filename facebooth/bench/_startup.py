"""``facebooth bench startup``: how long the command takes from the shell, start to exit.

Each run is a fresh ``python -m facebooth`` process, as a person or a script at the
booth starts it: ``facebooth --help`` (parsing only), and ``facebooth identify`` of one
walker on a gallery (``--db URL --frameset DIR``, or one prepared like the demo's under
``--out`` or a temporary folder: synthetic booth, calibration, training, enrolment;
the walker is the first enrolled person's later pass). The first run of each command
is reported apart as ``cold`` (whatever caches it fills: numba's kernels, the
calibration's look-up tables); then ``--repeats`` runs give the median and the minimum
wall seconds, and the CPU seconds of the process (user + system), which a busy machine
inflates less than the wall time. Issue 20's targets: ``--help`` 0.3 s, ``identify``
1.0 s (wall, warm).
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from facebooth._command import add_choice, add_count, emit
from facebooth._errors import CommandError, UsageError
from facebooth.bench._args import add_out, add_parser, add_repeats, add_seed

# Issue 20's targets, wall seconds on a warm cache.
TARGETS_S = {"help": 0.3, "identify": 1.0}


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "startup",
        run,
        "wall time of fresh facebooth processes (--help, identify of one walker)",
        __doc__,
    )
    add_choice(p, "--commands", ("all", "help", "identify"), "what to time (default all)")
    add_repeats(p, 5, "timed runs per command after the cold one (default 5)")
    p.add_argument(
        "--db", default=None, metavar="URL", help="gallery to identify against (with --frameset)"
    )
    p.add_argument(
        "--frameset", default=None, type=Path, metavar="DIR", help="walker to identify (with --db)"
    )
    add_count(p, "--subjects", 6, "enrolled people of a prepared gallery (default 6)")
    add_seed(p)
    add_out(p, "keep the prepared gallery here (default: a temporary folder, removed)")


def run(args) -> int:
    from facebooth.bench._environment import describe_environment

    if (args.db is None) != (args.frameset is None):
        raise UsageError("--db and --frameset go together (or neither: a gallery is prepared)")
    commands = {}
    if args.commands in ("all", "help"):
        commands["help"] = time_command(["--help"], repeats=args.repeats)
    if args.commands in ("all", "identify"):
        commands["identify"] = _time_identify(args)
    for name, r in commands.items():
        r.pop("stdout", None)
        r["target_s"] = TARGETS_S[name]
        r["meets_target"] = bool(r["median_s"] <= TARGETS_S[name])
    payload = {"repeats": args.repeats, "commands": commands, "environment": describe_environment()}
    if "identify" in commands and args.db is None:
        payload["gallery"] = {"subjects": args.subjects, "model": "shipped"}
        payload["seed"] = args.seed
    emit(args, payload, _summary(commands))
    return 0


def time_command(argv: list[str], *, repeats: int, env: dict | None = None) -> dict:
    """Wall and CPU seconds of ``python -m facebooth ARGV`` in fresh processes.

    Parameters
    ----------
    argv : list of str
        The command's arguments.
    repeats : int
        Timed runs after the first (cold) one.
    env : dict, optional
        The processes' environment (default: this one's).

    Returns
    -------
    dict
        ``argv``; ``cold_s`` and ``cold_cpu_s`` of the first run; ``median_s``,
        ``min_s``, ``cpu_median_s`` and ``runs_s`` of the others; ``stdout`` of the last
        run.

    Raises
    ------
    CommandError
        When a run exits with another code than 0 (its last line of stderr is the message).
    """
    walls, cpus, out = [], [], ""
    for _ in range(1 + repeats):
        wall, cpu, out = _run_once(argv, env)
        walls.append(wall)
        cpus.append(cpu)
    warm, warm_cpu = sorted(walls[1:]), sorted(cpus[1:])
    return {
        "argv": ["facebooth", *argv],
        "cold_s": walls[0],
        "cold_cpu_s": cpus[0],
        "median_s": _median(warm),
        "min_s": warm[0],
        "cpu_median_s": _median(warm_cpu),
        "runs_s": walls[1:],
        "stdout": out,
    }


def _run_once(argv, env) -> tuple[float, float, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "facebooth", *argv],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines() or ["(no message)"]
        raise CommandError(
            f"`facebooth {' '.join(argv)}` exited with {done.returncode}: {lines[-1]}"
        )
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def _median(sorted_values) -> float:
    n = len(sorted_values)
    mid = n // 2
    return sorted_values[mid] if n % 2 else 0.5 * (sorted_values[mid - 1] + sorted_values[mid])


def _time_identify(args) -> dict:
    with contextlib.ExitStack() as stack:
        if args.db is not None:
            db, frameset, env = args.db, args.frameset, None
        else:
            root = args.out
            if root is None:
                root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fb-startup-")))
            db, frameset, env = _prepared_gallery(Path(root), args)
        argv = ["identify", str(frameset), "--db", str(db), "--json"]
        result = time_command(argv, repeats=args.repeats, env=env)
    report = json.loads(result["stdout"])
    # the pipeline's own share, as identify measures it, beside the process's
    result["pipeline_s"] = report["timings_s"]["total"]
    result["decision"] = report["decision"]
    return result


def _prepared_gallery(root: Path, args):
    """The demo's gallery under ``root`` (its key file too); ``(url, walker, environment)``."""
    from facebooth.booth._demo import build_demo_gallery

    keys = root / "keys"  # the gallery's master key stays with it, out of ~/.config
    keys.mkdir(parents=True, exist_ok=True, mode=0o700)
    env = {**os.environ, "FACEBOOTH_KEY_DIR": str(keys)}
    with _environ(FACEBOOTH_KEY_DIR=str(keys)):
        db, entries, _models = build_demo_gallery(root, subjects=args.subjects, seed=args.seed)
    walker = next(e.path for e in entries if e.session == "1")
    return db, walker, env


@contextlib.contextmanager
def _environ(**values):
    """This process's environment with ``values`` set for the block, then as it was."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _summary(commands: dict) -> str:
    lines = []
    for r in commands.values():
        lines.append(
            f"{' '.join(r['argv'][:2])}: cold {r['cold_s']:.2f} s, warm median {r['median_s']:.2f} s "
            f"(min {r['min_s']:.2f} s, CPU {r['cpu_median_s']:.2f} s; target {r['target_s']} s)"
        )
    return "\n".join(lines)
