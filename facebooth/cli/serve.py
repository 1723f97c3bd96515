"""``facebooth serve``: the booth as a REST service (FastAPI on uvicorn).

Booths post frame sets (``POST /v1/captures``) and get the identify decision; operators
enrol, browse and erase subjects; auditors read the events and the audit log. Every /v1
route needs an API key (``facebooth keys create``) in the ``X-API-Key`` header; the schema
is at ``/openapi.json``, metrics at ``/metrics``. The gallery's calibration, models and
the booth's pipeline are loaded once per worker process and kept; ``--workers`` sets the
pool (default: the machine's cores). It listens on 127.0.0.1 unless told otherwise: put
it behind a TLS proxy before opening it to a network.
"""

from __future__ import annotations

from capture import DEFAULT_RIG_NAME
from facebooth._command import add_command, int_in
from facebooth.cli._db import add_db_flag


def register(subparsers) -> None:
    p = add_command(subparsers, "serve", run, "run the booth as a REST service", __doc__)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--port", type=int_in(0, 65535), default=8080, help="port to listen on (default 8080)"
    )
    add_db_flag(p)
    p.add_argument(
        "--rig",
        default=DEFAULT_RIG_NAME,
        help=f"rig name or rig file of the booths (default {DEFAULT_RIG_NAME})",
    )
    p.add_argument(
        "--workers",
        type=int_in(1, 256),
        default=None,
        help="processes running the pipeline (default: the machine's cores)",
    )
    p.add_argument(
        "--max-upload-mb",
        type=int_in(1, 4096),
        default=64,
        help="largest request body in MiB (default 64)",
    )


def run(args) -> int:
    import uvicorn

    from facebooth.service import create_app

    app = create_app(
        args.db,
        rig=args.rig,
        workers=args.workers,
        executor="process",
        max_upload_bytes=args.max_upload_mb * 1024 * 1024,
    )
    uvicorn.run(app, host=args.host, port=args.port, log_level="info", access_log=False)
    return 0
