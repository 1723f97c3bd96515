"""``facebooth bench concurrency``: several booths and operators on one gallery; is any write lost?

``--booths`` booth processes each enrol their share of ``--walkers`` people and identify
each right after enrolling them (a 1:N search over the gallery's template matrix, then
the identify event with its ranked candidates), while ``--operators`` operator processes
list the subjects, show one (its summary and captures) and erase the people who asked to
leave (every fourth walker). All of them use one gallery: a fresh SQLite file by default,
or ``--db`` (an empty SQLite or PostgreSQL gallery, on this machine).

The booths do not reconstruct faces: they write the rows a real enrolment and identify
write (:meth:`Gallery.enroll` with one capture and a float32 template of the booth
descriptor's size, :meth:`Gallery.record_identification` with the top candidates of a
search of the stored templates), so the figures measure the gallery, not the pipeline.

Afterwards everything is counted from the database: per operation ``requested``,
``stored`` (read operations store nothing: ``null``), ``lost`` = requested - stored,
``duplicated`` (rows stored more than once), ``errors`` (operations that raised) and
the latency quantiles ``p50_s`` / ``p95_s``. Every process stops at ``--timeout``; the
processes are spawned, so each has its own connections as separate booths would.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

from facebooth._command import add_json_flag, emit, float_in, int_in
from facebooth._errors import CommandError

KIND, VERSION, RIG = "normals", "bench-concurrency:1", "bench-rig"
TOP_K = 5
THRESHOLD = 0.5
LEAVER_EVERY = 4  # walker w asks to be erased when w % 4 == 3
WRITE_OPS = ("enroll", "identify", "delete")
READ_OPS = ("list", "show")
WORKLOAD = (
    "booths: Gallery.enroll of one capture with a float32 template of --dims values (the "
    "booth descriptor's size), then a 1:N search of the stored templates and "
    "Gallery.record_identification with the top 5 candidates, per walker; operators: "
    "Gallery.subjects, Gallery.subject + captures of one enrolled walker, "
    "Gallery.delete_subject of every fourth walker once enrolled; no face reconstruction"
)
_START_TIMEOUT_S = 120.0  # for every process to import what it needs


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "concurrency",
        help="booth and operator processes on one gallery: lost, duplicated and failed writes",
        description="Booth processes enrol and identify, operator processes list, show and "
        "erase subjects, all on one gallery at once; the rows are counted afterwards.",
    )
    p.add_argument("--booths", type=int_in(1, 32), default=4, help="booth processes (default 4)")
    p.add_argument(
        "--operators", type=int_in(0, 16), default=2, help="operator processes (default 2)"
    )
    p.add_argument(
        "--walkers", type=int_in(1, 10_000), default=40, help="people enrolled (default 40)"
    )
    p.add_argument(
        "--db",
        metavar="URL",
        default=None,
        help="an empty gallery: SQLite file or postgresql+psycopg://... on this machine "
        "(default: a fresh SQLite file in a temporary folder)",
    )
    p.add_argument("--dims", type=int_in(1, 4096), default=18, help="template size (default 18)")
    p.add_argument(
        "--timeout",
        type=float_in(1.0, 3600.0),
        default=300.0,
        metavar="S",
        help="every process stops after this many seconds (default 300)",
    )
    p.add_argument("--seed", type=int, default=0, help="template seed (default 0)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args):
    from facebooth.bench._environment import describe_environment

    with tempfile.TemporaryDirectory(prefix="facebooth-bench-concurrency-") as tmp:
        url = args.db or f"sqlite:///{Path(tmp) / 'gallery.sqlite'}"
        payload = measure(
            url,
            booths=args.booths,
            operators=args.operators,
            walkers=args.walkers,
            dims=args.dims,
            timeout_s=args.timeout,
            seed=args.seed,
            work_dir=Path(tmp),
        )
    payload["environment"] = describe_environment()
    lines = [
        f"{payload['backend']}: {args.booths} booths, {args.operators} operators, "
        f"{args.walkers} walkers in {payload['wall_s']:.1f} s: lost {payload['lost']}, "
        f"duplicated {payload['duplicated']}, errors {payload['errors']}"
    ]
    for op, row in payload["operations"].items():
        lines.append(
            f"  {op:<9} requested {row['requested']:>4}  stored {row['stored']!s:>4}  "
            f"lost {row['lost']!s:>3}  errors {row['errors']:>3}  p50 {_ms(row['p50_s'])}  "
            f"p95 {_ms(row['p95_s'])}"
        )
    emit(args, payload, "\n".join(lines))
    return 1 if payload["lost"] or payload["duplicated"] or payload["errors"] else 0


def _ms(seconds) -> str:
    return "   -   " if seconds is None else f"{1000 * seconds:6.1f} ms"


def subject_of(walker: int) -> str:
    return f"walker-{walker:05d}"


def is_leaver(walker: int) -> bool:
    return walker % LEAVER_EVERY == LEAVER_EVERY - 1


def _hash(run: str, walker: int, what: str) -> str:
    return hashlib.sha256(f"{run}:{walker}:{what}".encode()).hexdigest()


def measure(
    url: str,
    *,
    booths: int,
    operators: int,
    walkers: int,
    dims: int,
    timeout_s: float,
    seed: int,
    work_dir: Path,
) -> dict:
    """Run the workload on the gallery at ``url`` (created if empty) and count what it stored."""
    from gallery_db import Gallery, describe_url

    with Gallery(url, create=True) as g:
        stats = g.stats()
        backend, where = g.backend, describe_url(g.url)
    if stats.subjects or sum(stats.events.values()):
        raise CommandError(
            f"bench concurrency needs an empty gallery (it counts every row afterwards); "
            f"{where} has {stats.subjects} subjects and {sum(stats.events.values())} events"
        )
    run_id = hashlib.sha256(f"{time.time_ns()}:{where}".encode()).hexdigest()[:12]
    leavers = [w for w in range(walkers) if is_leaver(w)] if operators else []
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(booths + operators + 1)
    booths_done = context.Event()
    deadline = time.time() + _START_TIMEOUT_S + timeout_s
    processes = []
    for b in range(booths):
        mine = [w for w in range(walkers) if w % booths == b]
        out = work_dir / f"booth{b}.json"
        args = (url, run_id, b, mine, dims, seed, str(out), barrier, deadline)
        processes.append(("booth", context.Process(target=_booth, args=args), out))
    for o in range(operators):
        mine = [w for w in leavers if (w // LEAVER_EVERY) % operators == o]
        out = work_dir / f"operator{o}.json"
        args = (url, o, mine, walkers, str(out), barrier, booths_done, deadline)
        processes.append(("operator", context.Process(target=_operator, args=args), out))
    for _, p, _ in processes:
        p.start()
    timed_out = False
    try:
        barrier.wait(timeout=_START_TIMEOUT_S)
        t0 = time.monotonic()
        deadline = time.time() + timeout_s
        for role, p, _ in processes:
            if role == "booth":
                p.join(timeout=max(0.0, deadline - time.time()))
        booths_done.set()
        for _, p, _ in processes:
            p.join(timeout=max(0.0, deadline - time.time()) + 5.0)
        wall = time.monotonic() - t0
    finally:
        for _, p, _ in processes:
            if p.is_alive():
                timed_out = True
                p.terminate()
                p.join(timeout=10)
    results = [json.loads(out.read_text()) if out.exists() else None for _, _, out in processes]
    payload = _count(url, run_id, walkers, leavers, results)
    crashed = sum(1 for _, p, _ in processes if p.exitcode != 0)
    payload["crashed_processes"] = crashed
    payload["errors"] += crashed  # a process that died raised at least once
    payload.update(
        {
            "backend": backend,
            "db": where,
            "booths": booths,
            "operators": operators,
            "walkers": walkers,
            "dims": dims,
            "workload": WORKLOAD,
            "timeout_s": timeout_s,
            "timed_out": timed_out or any(r is None or r["timed_out"] for r in results),
            "wall_s": wall,
        }
    )
    return payload


def _count(url, run_id, walkers, leavers, results) -> dict:
    """Per operation: requested, stored (counted from the database), lost, duplicated, ..."""
    from gallery_db import Gallery

    latencies = {op: [] for op in (*WRITE_OPS, *READ_OPS)}
    errors = {op: 0 for op in latencies}
    examples = {op: [] for op in latencies}
    attempts = {op: 0 for op in READ_OPS}
    erased, searched_again = set(), 0
    for result in results:
        if result is None:  # killed at the deadline: what it did is still counted below
            continue
        for op, times in result["latencies"].items():
            latencies[op] += times
        for op, messages in result["errors"].items():
            errors[op] += len(messages)
            for m in messages:
                if m not in examples[op] and len(examples[op]) < 3:
                    examples[op].append(m)
        for op in READ_OPS:
            attempts[op] += result.get("attempts", {}).get(op, 0)
        erased.update(result.get("erased", ()))
        searched_again += result.get("searched_again", 0)
    with Gallery(url) as g:
        present = {s.subject_id for s in g.subjects()}
        stats = g.stats()
        events = [e for e in g.events(kind="identify", limit=None) if e.booth_id]
    ours = [e for e in events if e.booth_id.startswith(f"bench-{run_id}-")]
    probes = {_hash(run_id, w, "probe") for w in range(walkers)}
    identified = [e.capture_hash for e in ours if e.capture_hash in probes]
    everyone = {subject_of(w) for w in range(walkers)}
    leaving = {subject_of(w) for w in leavers}
    requested = {
        "enroll": walkers,
        "identify": walkers,
        "delete": len(leavers),
        "list": attempts["list"],
        "show": attempts["show"],
    }
    stored = {
        "enroll": len((present & everyone) | (erased & leaving)),
        "identify": len(set(identified)),
        "delete": len((erased & leaving) - present),
        "list": None,
        "show": None,
    }
    duplicated = {
        "enroll": max(0, stats.captures - len(present)),  # one capture per enrolled walker
        "identify": len(identified) - len(set(identified)),
        "delete": 0,
    }
    operations = {}
    for op in latencies:
        times = latencies[op]
        write = op in WRITE_OPS
        operations[op] = {
            "requested": requested[op],
            "stored": stored[op],
            "lost": requested[op] - stored[op] if write else None,
            "duplicated": duplicated[op] if write else None,
            "errors": errors[op],
            "p50_s": float(np.percentile(times, 50)) if times else None,
            "p95_s": float(np.percentile(times, 95)) if times else None,
        }
    return {
        "requested": requested,
        "stored": stored,
        "lost": sum(operations[op]["lost"] for op in WRITE_OPS),
        "duplicated": sum(operations[op]["duplicated"] for op in WRITE_OPS),
        "errors": sum(errors.values()),
        "p50_s": {op: row["p50_s"] for op, row in operations.items()},
        "p95_s": {op: row["p95_s"] for op, row in operations.items()},
        "operations": operations,
        "searched_again": searched_again,
        "error_examples": {op: m for op, m in examples.items() if m},
    }


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:300]}"


def _write_result(out: str, result: dict) -> None:
    path = Path(out)
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(result))
    part.replace(path)


def _booth(url, run_id, booth, walkers, dims, seed, out, barrier, deadline) -> None:
    """A booth process: enrol each of ``walkers``, then identify them (see the module)."""
    import recognition  # noqa: F401  (imported by record_identification: before the start)
    from gallery_db import CaptureData, Gallery, TemplateData, UnknownSubjectError

    result = {"latencies": {"enroll": [], "identify": []}, "errors": {"enroll": [], "identify": []}}
    result["timed_out"] = False
    result["searched_again"] = 0
    rng = np.random.default_rng([seed, booth])
    booth_id = f"bench-{run_id}-booth{booth}"
    g = Gallery(url)
    try:
        barrier.wait(timeout=_START_TIMEOUT_S)
        for w in walkers:
            if time.time() > deadline:
                result["timed_out"] = True
                break
            vector = rng.standard_normal(dims).astype(np.float32)
            capture = CaptureData(
                content_hash=_hash(run_id, w, "enrol"),
                rig=RIG,
                templates=[TemplateData(KIND, VERSION, vector)],
                session="s1",
                booth_id=booth_id,
                quality={"coverage": 0.95},
            )
            t0 = time.perf_counter()
            try:
                g.enroll(subject_of(w), [capture], name=f"Walker {w}")
                result["latencies"]["enroll"].append(time.perf_counter() - t0)
            except Exception as exc:
                result["errors"]["enroll"].append(_one_line(exc))
            probe = vector + 0.1 * rng.standard_normal(dims).astype(np.float32)
            t0 = time.perf_counter()
            try:
                for attempt in range(3):
                    candidates = _search(g, probe)
                    decision = (
                        "known" if candidates and candidates[0][1] >= THRESHOLD else "unknown"
                    )
                    try:
                        g.record_identification(
                            candidates,
                            decision=decision,
                            threshold=THRESHOLD,
                            capture_hash=_hash(run_id, w, "probe"),
                            booth_id=booth_id,
                            rig=RIG,
                            template_kind=KIND,
                            template_version=VERSION,
                        )
                        break
                    except UnknownSubjectError:  # a candidate was erased since the search
                        if attempt == 2:
                            raise
                        result["searched_again"] += 1
                result["latencies"]["identify"].append(time.perf_counter() - t0)
            except Exception as exc:
                result["errors"]["identify"].append(_one_line(exc))
    finally:
        g.close()
        _write_result(out, result)


def _search(g, probe) -> list[tuple[str, float]]:
    tm = g.template_matrix(KIND, VERSION)
    if tm.matrix.shape[0] == 0:
        return []
    m = tm.matrix / np.linalg.norm(tm.matrix, axis=1, keepdims=True)
    scores = m @ (probe / np.linalg.norm(probe))
    best = {}
    for sid, score in zip(tm.subject_ids, scores.tolist(), strict=True):
        best[sid] = max(score, best.get(sid, -np.inf))
    ranked = sorted(best.items(), key=lambda item: (-item[1], item[0]))
    return ranked[:TOP_K]


def _operator(url, operator, leavers, walkers, out, barrier, booths_done, deadline) -> None:
    """An operator process: list, show one subject, erase the leavers once they are enrolled."""
    from gallery_db import Gallery

    ops = ("list", "show", "delete")
    result = {"latencies": {op: [] for op in ops}, "errors": {op: [] for op in ops}}
    result.update({"attempts": {"list": 0, "show": 0}, "erased": [], "timed_out": False})
    rng = np.random.default_rng(1000 + operator)
    pending = {subject_of(w) for w in leavers}
    leaving = {subject_of(w) for w in range(walkers) if is_leaver(w)}
    max_rounds = 20 * walkers + 100
    g = Gallery(url)
    try:
        barrier.wait(timeout=_START_TIMEOUT_S)
        for _ in range(max_rounds):
            if time.time() > deadline:
                result["timed_out"] = True
                break
            finished = booths_done.is_set()  # read before the listing: then it is the last
            result["attempts"]["list"] += 1
            t0 = time.perf_counter()
            try:
                present = {s.subject_id for s in g.subjects()}
                result["latencies"]["list"].append(time.perf_counter() - t0)
            except Exception as exc:
                result["errors"]["list"].append(_one_line(exc))
                continue
            staying = sorted(present - leaving)
            if staying:
                sid = staying[int(rng.integers(len(staying)))]
                result["attempts"]["show"] += 1
                t0 = time.perf_counter()
                try:
                    g.subject(sid)
                    g.captures(sid)
                    result["latencies"]["show"].append(time.perf_counter() - t0)
                except Exception as exc:
                    result["errors"]["show"].append(_one_line(exc))
            for sid in sorted(pending & present):
                t0 = time.perf_counter()
                try:
                    g.delete_subject(sid)
                    result["latencies"]["delete"].append(time.perf_counter() - t0)
                    result["erased"].append(sid)
                except Exception as exc:
                    result["errors"]["delete"].append(_one_line(exc))
                pending.discard(sid)  # one request per leaver, as at the front desk
            if finished:
                break  # whoever is still pending was never enrolled (a lost enrolment)
            time.sleep(0.01)
    finally:
        g.close()
        _write_result(out, result)
