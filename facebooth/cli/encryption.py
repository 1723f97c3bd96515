"""``facebooth encryption init | status | rotate``: the gallery's encryption at rest.

Templates, names, capture hashes and source paths, and stored files are sealed
(AES-GCM) under a data key per subject; the data keys are wrapped under the gallery's
master key, from ``FACEBOOTH_MASTER_KEY`` or the gallery's key file (``init`` creates
it, 0600, in ``$FACEBOOTH_KEY_DIR``, else ``$XDG_CONFIG_HOME/facebooth/keys``, else
``~/.config/facebooth/keys``; never inside the gallery). Back the key file up apart from
the gallery: without it nothing biometric can be read. Erasing a subject destroys its
data key. ``rotate`` re-wraps every data key under a new master key (a new key file, or
``FACEBOOTH_NEW_MASTER_KEY`` when the key comes from the environment); the old key then
opens nothing. No command prints a key.

(The name ``keys`` is left for the service's API keys.)
"""

from __future__ import annotations

import os
import warnings

from facebooth._command import emit, jsonable
from facebooth.cli._db import add_action, key_notices


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "encryption", help="the gallery's encryption at rest (init, status, rotate)"
    )
    sub = parser.add_subparsers(dest="encryption_command", metavar="ACTION", required=True)
    add_action(
        sub,
        "init",
        help="create the gallery (if new) and its master key file (0600)",
        func=run_init,
    )
    add_action(
        sub, "status", help="which key protects the gallery and what is sealed", func=run_status
    )
    add_action(sub, "rotate", help="re-wrap every data key under a new master key", func=run_rotate)


def _open(args, *, create: bool):
    from facebooth.booth import open_gallery

    with key_notices():
        return open_gallery(args.db, create=create)


def run_init(args):
    from gallery_db import KeyFileCreatedWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", KeyFileCreatedWarning)
        from facebooth.booth import open_gallery

        g = open_gallery(args.db, create=True)
    created = [str(w.message) for w in caught if issubclass(w.category, KeyFileCreatedWarning)]
    with g:
        status = g.encryption_status()
    if created:
        summary = f"gallery {g.describe()} (id {status.gallery_id}): {created[0]}"
    elif status.key_source is not None:
        summary = (
            f"gallery {g.describe()} (id {status.gallery_id}) has its master key already "
            f"(from {status.key_source}); nothing to do"
        )
    else:
        raise RuntimeError(
            f"gallery {g.describe()} exists but its master key is missing: {status.key_problem}"
        )
    payload = {"created_key_file": bool(created), **jsonable(status)}
    emit(args, payload, summary)


def run_status(args):
    with _open(args, create=False) as g:
        st = g.encryption_status()
    key = (
        f"master key {st.master_key_id} from {st.key_source}"
        if st.key_source
        else f"master key {st.master_key_id} MISSING: {st.key_problem}"
    )
    lines = [
        f"gallery {g.describe()} (id {st.gallery_id}): {key}",
        f"  sealed: {st.templates_sealed} templates, {st.names_sealed} names, "
        f"{st.captures_sealed} captures, {st.files_sealed} stored files; "
        f"{st.data_keys} data keys for {st.subjects} subjects",
    ]
    if st.files_plain:
        lines.append(f"  stored files NOT sealed: {st.files_plain} (run `facebooth db upgrade`)")
    if st.files_missing:
        lines.append(f"  stored files missing: {st.files_missing}")
    lines.append("  protected: " + "; ".join(st.protected))
    lines.append("  not encrypted: " + "; ".join(st.not_protected))
    emit(args, jsonable(st), "\n".join(lines))
    return 1 if st.key_source is None else None


def run_rotate(args):
    from gallery_db import MasterKey, env_master_key, key_file, write_key_file
    from gallery_db._keys import MASTER_KEY_ENV, NEW_MASTER_KEY_ENV, pending_key_file

    with _open(args, create=False) as g:
        g._master_key()  # refuses (one line) when the current key is missing
        path = key_file(g.gallery_id)
        if g.key_source == MASTER_KEY_ENV:
            new = env_master_key(NEW_MASTER_KEY_ENV)
            if new is None:
                raise RuntimeError(
                    f"the master key comes from {MASTER_KEY_ENV}: put the new one in "
                    f"{NEW_MASTER_KEY_ENV} (32 bytes, base64) to rotate it"
                )
            n = g.rotate_master_key(new)
            where = f"set {MASTER_KEY_ENV} to the new key ({NEW_MASTER_KEY_ENV}) from now on"
        else:
            pending = pending_key_file(path)
            new = MasterKey.generate(str(path))
            # The new key is on disk (0600) before the database changes: a crash between
            # the commit and the rename leaves it as KEY.new, which the gallery finds.
            write_key_file(pending, new, g.gallery_id, replace=True)
            try:
                n = g.rotate_master_key(new)
            except BaseException:
                pending.unlink(missing_ok=True)
                raise
            os.replace(pending, path)
            where = (
                f"the key file {path} now holds it; back it up again (the old backup opens nothing)"
            )
        payload = {"gallery_id": g.gallery_id, "data_keys": n, "master_key_id": new.key_id}
    emit(args, payload, f"re-wrapped {n} data keys under master key {new.key_id}; {where}")


__all__ = ["register"]
