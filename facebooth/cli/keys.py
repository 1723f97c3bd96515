"""``facebooth keys create | list | revoke``: the service's API keys.

A key has a role: ``booth`` (submits captures, reads its own booth's decisions; its name
is the booth id recorded in its events), ``operator`` (enrols, deletes, browses the
gallery) or ``auditor`` (reads events and the audit log, no biometric data). ``create``
prints the key once: the gallery keeps only its argon2id hash, so a lost key is revoked
and replaced, never recovered. ``revoke KEY_ID`` refuses the key from then on (a running
server notices at the key's next request).
"""

from __future__ import annotations

from facebooth._command import emit, jsonable
from facebooth.cli._db import add_action, open_gallery

ROLES = ("booth", "operator", "auditor")  # gallery_db.API_ROLES, without importing it here


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "keys", help="create, list and revoke the service's API keys", description=__doc__
    )
    sub = parser.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    create = add_action(sub, "create", help="create a key (shown once)", func=run_create)
    create.add_argument("--role", required=True, choices=ROLES, help="what the key may do")
    create.add_argument("--name", required=True, help="who holds it (a booth key: the booth's id)")
    ls = add_action(sub, "list", help="list the keys (without secrets)", func=run_list)
    ls.add_argument("--active", action="store_true", help="leave out revoked keys")
    revoke = add_action(sub, "revoke", help="revoke a key", func=run_revoke)
    revoke.add_argument("key_id", metavar="KEY_ID", help="the key's id (see `keys list`)")


def _key_json(info) -> dict:
    out = jsonable(info)
    out["revoked"] = info.revoked
    return out


def run_create(args):
    with open_gallery(args) as g:
        created = g.create_api_key(args.name, args.role)
    payload = {"key": created.key, **_key_json(created.info)}
    emit(
        args,
        payload,
        f"{created.key}\n"
        f"key {created.info.key_id}: role {created.info.role}, name {created.info.name}. "
        "Keep it now: it is not shown again (the gallery keeps only its hash).",
    )


def run_list(args):
    with open_gallery(args) as g:
        keys = g.api_keys(include_revoked=not args.active)
    rows = [("key id", "role", "name", "created", "revoked")]
    rows += [
        (
            k.key_id,
            k.role,
            k.name,
            k.created_at.strftime("%Y-%m-%d %H:%M:%SZ"),
            k.revoked_at.strftime("%Y-%m-%d %H:%M:%SZ") if k.revoked_at else "",
        )
        for k in keys
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"{len(keys)} keys")
    emit(args, {"keys": [_key_json(k) for k in keys]}, "\n".join(lines))


def run_revoke(args):
    with open_gallery(args) as g:
        info = g.revoke_api_key(args.key_id)
    emit(args, _key_json(info), f"key {info.key_id} ({info.role}, {info.name}) is revoked")
