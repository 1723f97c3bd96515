"""Booths that write to one gallery at once: run in threads or in spawned processes.

Each booth enrols its own subjects and, for each, records an identification naming it, a
failed capture and a setting: every kind of write that reads before it writes. What it
stored is counted from the database afterwards.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from gallery_db import CaptureData, Gallery, TemplateData

KIND, VERSION, DIMS = "normals", "v1", 18


def subject_id(booth: int, k: int) -> str:
    return f"b{booth}-s{k}"


def run_booth(url: str, booth: int, n: int, start_at: float) -> list[str]:
    """Do booth ``booth``'s ``n`` rounds of writes from ``start_at`` (time.time()); return the errors."""
    import recognition  # noqa: F401  (what record_identification imports, before the start)

    errors = []
    rng = np.random.default_rng(booth)
    g = Gallery(url)
    try:
        time.sleep(max(0.0, start_at - time.time()))
        for k in range(n):
            sid = subject_id(booth, k)
            digest = hashlib.sha256(f"{booth}:{k}".encode()).hexdigest()
            try:
                g.enroll(
                    sid,
                    [
                        CaptureData(
                            content_hash=digest,
                            rig="rig-a",
                            templates=[
                                TemplateData(KIND, VERSION, rng.standard_normal(DIMS).astype("f4"))
                            ],
                        )
                    ],
                )
                g.record_identification(
                    [(sid, 0.9)],
                    decision="known",
                    threshold=0.5,
                    capture_hash=digest,
                    booth_id=f"booth{booth}",
                )
                g.record_failed_capture(
                    "too dark", stage="ambient", subject_id=sid, booth_id=f"booth{booth}"
                )
                g.set_setting(f"booth{booth}", k)
            except Exception as exc:  # counted, the booth goes on
                errors.append(f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
    finally:
        g.close()
    return errors
