"""The booth's seconds-long work, off the event loop: a pool of workers, each with its
booth loaded once (rig, active calibration, models) and kept between requests.

:class:`Engine` holds one loaded :class:`facebooth.booth.Booth` and does the work of the
routes (reconstruct and identify, enrol, verify, identify a photo, render a stored
capture), returning plain JSON values. :class:`Workers` runs it: in a process pool (the
default: the pipeline is CPU-bound Python and NumPy, so processes use every core; each
process builds its own engine once, in the pool's initializer) or in a thread pool (one
engine shared, cheaper to start; what the tests use). Errors leave a process worker as
:class:`~facebooth.service._errors.ApiError`, which pickles whole.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import copy
import io
import multiprocessing
import os
import secrets
import tempfile
import time
from pathlib import Path

import numpy as np

from facebooth.service._errors import ApiError, classify

RENDERINGS = ("normals.png", "albedo.png", "height.png", "mesh.ply")
"""What a stored capture can be rendered as."""

RECONSTRUCTION_ROLE = "reconstruction"
"""Role of the file a capture enrolled through the service keeps: its reconstruction
(normals, albedo, height, mask, pixel size) as a sealed ``.npz``."""


class Engine:
    """A loaded booth and the service's work on it.

    Parameters
    ----------
    db_url : str
        The gallery.
    rig : str or capture.Rig
        The booth's rig.

    The booth is loaded here, once: when the gallery has no active calibration for the
    rig or no trained models, :attr:`problem` says so and every job refuses with 409
    (reads of the gallery do not need the booth).
    """

    def __init__(self, db_url, rig):
        from capture import DEFAULT_RIG_NAME
        from facebooth.booth import Booth
        from gallery_db import NotFoundError

        self.booth = None
        self.problem = None
        try:
            booth = Booth(db_url, rig=rig or DEFAULT_RIG_NAME)
        except NotFoundError as exc:
            self.problem = f"the gallery has no trained models ({exc}); run `facebooth train`"
            return
        try:
            booth.calibration  # noqa: B018 - loaded once, shared by every copy
        except NotFoundError as exc:
            booth.close()
            self.problem = f"{exc}; run `facebooth calibrate --store`"
            return
        self.booth = booth

    def close(self) -> None:
        if self.booth is not None:
            self.booth.close()

    def _booth(self, booth_id):
        if self.booth is None:
            raise ApiError(409, "not_ready", self.problem)
        booth = copy.copy(self.booth)  # shares gallery, models and calibration
        booth.booth_id = booth_id
        return booth

    # -- jobs ------------------------------------------------------------------------------
    def ready(self) -> str:
        """``"ready"``, or why the booth's jobs are refused."""
        return "ready" if self.booth is not None else self.problem

    def identify(self, folder, booth_id, top_k) -> dict:
        """Reconstruct the frame set in ``folder`` and search the gallery (event stored)."""
        booth = self._booth(booth_id)
        capture = booth.reconstruct(folder)
        started = time.perf_counter()
        try:
            found = booth.search(capture, top_k=top_k)
        except ValueError as exc:  # nobody enrolled for the active descriptor yet
            raise ApiError(409, "no_templates", str(exc)) from None
        timings = dict(capture.reconstruction.timings)
        timings["search"] = time.perf_counter() - started
        return {
            "decision": found.decision,
            "threshold": found.threshold,
            "estimated_fmr": booth.models.target_fmr,
            "candidates": [
                {"subject": c.subject, "score": float(c.score), "rank": c.rank}
                for c in found.candidates
            ],
            "event_id": found.event_id,
            "quality": _quality(capture),
            "timings_s": timings,
            "crop_method": capture.details.crop.method,
        }

    def enrol(self, subject, folders, name, add, booth_id) -> dict:
        """Enrol ``subject`` from the frame sets in ``folders`` in one transaction, each
        capture keeping its reconstruction (sealed) for the renderings."""
        from facebooth.booth import _services
        from facebooth.booth._cones import cone_template_data
        from facebooth.booth._walker import CaptureRejected, check_enrolment_quality
        from gallery_db import DuplicateSubjectError

        booth = self._booth(booth_id)
        gallery = booth.gallery
        if not add and gallery.has_subject(subject):
            raise DuplicateSubjectError(f"subject {subject!r} is already enrolled")
        _, calibration_id = booth.calibration
        written, captures, figures = [], [], []
        try:
            for folder in folders:
                capture = booth.reconstruct(folder, subject_id=subject, align=True)
                try:  # the booth's enrolment gate (Booth.enrol does the same)
                    check_enrolment_quality(capture.quality)
                except CaptureRejected as exc:
                    booth._failed(exc.reason, exc.stage, capture.frameset, folder, subject)
                    raise
                data = _services.capture_data(
                    capture.frameset,
                    capture.reconstruction,
                    capture.vector,
                    booth.models,
                    calibration_id=calibration_id,
                    booth_id=booth_id,
                    extra_templates=(cone_template_data(capture.aligned),),
                )
                # a random name: a duplicate capture must not collide with the stored file
                path = gallery.file_path(subject, f"reconstruction-{secrets.token_hex(12)}.npz")
                _write_reconstruction(path, capture.reconstruction)
                written.append(path)
                captures.append(_with_file(data, path))
                figures.append(
                    {"quality": _quality(capture), "timings_s": capture.reconstruction.timings}
                )
            if add:
                result = gallery.add_captures(subject, captures)
            else:
                result = gallery.enroll(subject, captures, name=name)
        except BaseException:
            for path in written:  # never a plaintext file left behind in the gallery
                path.unlink(missing_ok=True)
            raise
        return {
            "subject": subject,
            "captures": [
                {"id": cid, **fig} for cid, fig in zip(result.capture_ids, figures, strict=True)
            ],
            "templates": len(result.template_ids),
        }

    def verify(self, subject, folder, booth_id) -> dict:
        booth = self._booth(booth_id)
        return dict(booth.verify(subject, folder))

    def identify_image(self, path, booth_id, top_k, encoding) -> dict:
        from capture import read_image
        from facebooth.cli.identify_image import srgb_to_linear

        booth = self._booth(booth_id)
        image = read_image(path)
        if encoding == "srgb":
            image = srgb_to_linear(image)
        result = booth.identify_image(image, top_k=top_k)
        return {
            "decision": result.decision,
            "distance_threshold": result.threshold,
            "threshold_source": result.threshold_source,
            "template_version": result.version,
            "candidates": [
                {"subject": m.subject, "distance": m.distance, "similarity": m.similarity}
                for m in result.candidates
            ],
            "event_id": result.event_id,
        }

    def render(self, capture_id, what) -> bytes:
        """A stored capture's normal map, albedo, false-colour height (PNG) or mesh (PLY)."""
        booth = self._booth(None)
        raw = booth.gallery.read_file(capture_id, RECONSTRUCTION_ROLE)
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        return render(arrays, what)


def _quality(capture) -> dict:
    q = {}
    for key, value in capture.reconstruction.quality.items():
        if isinstance(value, bool | int | float | str):
            q[key] = None if isinstance(value, float) and not np.isfinite(value) else value
    frames = capture.frameset.quality()
    q["saturated_any_fraction"] = frames["saturated_any_fraction"]
    q["too_dark_fraction"] = frames["too_dark_fraction"]
    return q


def _with_file(data, path):
    from dataclasses import replace

    return replace(data, files={RECONSTRUCTION_ROLE: path})


def _write_reconstruction(path: Path, recon) -> None:
    buf = io.BytesIO()
    np.savez(
        buf,
        normals=np.asarray(recon.normals, np.float32),
        albedo=np.asarray(recon.albedo, np.float32),
        height=np.asarray(recon.height, np.float32),
        mask=np.asarray(recon.mask, bool),
        mm_per_pixel=np.float64(recon.mm_per_pixel),
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(buf.getvalue())


def render(arrays: dict, what: str) -> bytes:
    """Encode a stored reconstruction's ``what`` (one of :data:`RENDERINGS`) in memory."""
    import cv2

    from facebooth.outputs._export import write_ply
    from facebooth.outputs._images import false_colour, normals_to_rgb, scalar_to_gray
    from reconstruct import height_to_mesh

    if what == "mesh.ply":
        albedo = arrays["albedo"]
        mesh = height_to_mesh(
            arrays["height"],
            mm_per_pixel=float(arrays["mm_per_pixel"]),
            normals=arrays["normals"],
            albedo=np.clip(np.nan_to_num(albedo / max(np.nanmax(albedo), 1e-12)), 0, 1),
        )
        with tempfile.TemporaryDirectory(prefix="facebooth-mesh-") as tmp:
            return write_ply(Path(tmp) / "mesh.ply", mesh).read_bytes()
    if what == "normals.png":
        image = normals_to_rgb(arrays["normals"])
    elif what == "albedo.png":
        image = scalar_to_gray(arrays["albedo"])
    elif what == "height.png":
        image = false_colour(arrays["height"])
    else:
        raise ApiError(
            404, "not_found", f"a capture renders as {', '.join(RENDERINGS)}; not {what!r}"
        )
    if image.ndim == 3:
        image = image[:, :, ::-1]  # OpenCV encodes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise OSError(f"could not encode {what}")
    return buf.tobytes()


# -- the pool ------------------------------------------------------------------------------
_PROCESS_ENGINE: Engine | None = None


def _start_process(db_url, rig) -> None:
    global _PROCESS_ENGINE
    os.umask(0o077)  # what a worker writes (stored files) is its owner's only
    _PROCESS_ENGINE = Engine(db_url, rig)


def _in_process(name, *args):
    try:
        return getattr(_PROCESS_ENGINE, name)(*args)
    except Exception as exc:  # only ApiError pickles whole across the pool
        raise classify(exc) from None


class Workers:
    """Runs :class:`Engine` jobs off the event loop; counts the jobs waiting or running.

    Parameters
    ----------
    db_url : str
    rig : str or capture.Rig
    workers : int, optional
        Pool size (default: the machine's cores).
    executor : {"process", "thread"}
    """

    def __init__(self, db_url, rig, *, workers=None, executor="process"):
        if executor not in ("process", "thread"):
            raise ValueError(f"executor must be 'process' or 'thread'; got {executor!r}")
        n = workers or os.cpu_count() or 1
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"workers must be an int >= 1; got {workers!r}")
        self.size = n
        self.kind = executor
        self.pending = 0
        if executor == "thread":
            self.engine = Engine(db_url, rig)
            self._pool = concurrent.futures.ThreadPoolExecutor(n, thread_name_prefix="booth")
        else:
            self.engine = None
            # spawn: a forked child would inherit the server's threads and its locks
            self._pool = concurrent.futures.ProcessPoolExecutor(
                n,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start_process,
                initargs=(db_url, rig),
            )

    async def run(self, name: str, *args):
        """Run job ``name`` with ``args`` in the pool; its result."""
        loop = asyncio.get_running_loop()
        if self.kind == "thread":
            call = (getattr(self.engine, name), *args)
        else:
            call = (_in_process, name, *args)
        self.pending += 1
        try:
            return await loop.run_in_executor(self._pool, *call)
        finally:
            self.pending -= 1

    async def start(self) -> list[str]:
        """Start every worker now and load its booth (a process pool starts its processes
        on demand: without this the first walkers would wait for the loading); what each
        worker's :meth:`Engine.ready` says."""
        if self.kind == "thread":
            return [self.engine.ready()]
        return list(await asyncio.gather(*(self.run("ready") for _ in range(self.size))))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self.engine is not None:
            self.engine.close()
