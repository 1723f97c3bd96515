"""Frame sets uploaded to the service, written to a private temporary folder.

A request brings a frame set as multipart parts (``frameset``: its ``frameset.json``;
``frames``: one part per image, named by its file name) or as one zip (``archive``) of
the same files, at its top or in one folder. Nothing of it reaches the gallery: the
files go to a new 0700 folder that the request removes when it is done, and the booth
reads them from there with :func:`capture.load_frameset`, whose checks apply unchanged
(``frameset.json`` bounded and strict, images inside the folder, every header read and
matched to the rig before anything is decoded).

Before that, while the upload is copied, each image's header is read: an image that
claims more pixels than the booth's camera takes is refused with 413 (a 300-byte PNG may
claim 20000x20000 pixels). The request's size is bounded before any of it is parsed (see
:class:`BodyLimit`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import struct
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from facebooth.service._errors import ApiError, body

MANIFEST = "frameset.json"
MAX_NAME = 128
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_CHUNK = 1 << 20


def _limits():
    from capture._imageheader import MAX_IMAGE_BYTES
    from capture._io import MAX_FRAMES, MAX_MANIFEST_BYTES

    return MAX_IMAGE_BYTES, MAX_FRAMES, MAX_MANIFEST_BYTES


class BodyLimit:
    """ASGI middleware: a request body larger than ``max_bytes`` is refused with 413.

    A declared ``Content-Length`` above the limit is answered at once, without reading
    the body; a body without one (chunked) is counted while it is read and refused when
    it passes the limit.
    """

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = int(max_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or ()).get(b"content-length")
        too_large = ApiError(
            413, "too_large", f"the request body exceeds {self.max_bytes} bytes", "body"
        )
        if declared is not None:
            try:
                if int(declared) > self.max_bytes:
                    return await _answer(send, too_large)
            except ValueError:
                return await _answer(
                    send, ApiError(400, "bad_request", "Content-Length is not a number", "body")
                )
        seen, exceeded, answered = 0, False, False

        async def limited():
            nonlocal seen, exceeded
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    exceeded = True
                    raise too_large
            return message

        async def sending(message):
            # A parser that met the limit may turn the error into its own (FastAPI's form
            # parser answers 400): once the limit was passed, the answer is this 413.
            nonlocal answered
            if not exceeded:
                return await send(message)
            if not answered:
                answered = True
                await _answer(send, too_large)

        return await self.app(scope, limited, sending)


async def _answer(send, error: ApiError) -> None:
    import json

    payload = json.dumps(body(error.code, error.message, error.field)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": error.status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(payload)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": payload})


def _plain_name(name, field: str) -> str:
    """A file name of the upload: no folders, not hidden, printable, short."""
    if not isinstance(name, str) or not name:
        raise ApiError(400, "bad_request", f"every {field} part needs a file name", field)
    if (
        len(name) > MAX_NAME
        or not name.isprintable()
        or "/" in name
        or "\\" in name
        or name.startswith(".")
    ):
        raise ApiError(
            400,
            "bad_request",
            f"{field} file name must be a plain name of at most {MAX_NAME} characters, "
            f"without folders, not hidden; got {name[:60]!r}",
            field,
        )
    return name


def _copy(source, target: Path, limit: int, what: str, field: str) -> None:
    """Copy the open binary ``source`` to ``target`` (0600), refusing more than ``limit``."""
    total = 0
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    with os.fdopen(fd, "wb") as out:
        while True:
            chunk = source.read(min(_CHUNK, limit + 1 - total))
            if not chunk:
                break
            total += len(chunk)
            if total > limit:
                raise ApiError(413, "too_large", f"{what} exceeds {limit} bytes", field)
            out.write(chunk)


def _png_claim(path: Path) -> tuple[int, int] | None:
    with open(path, "rb") as fh:
        head = fh.read(24)
    if len(head) == 24 and head.startswith(_PNG_MAGIC) and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    return None


def check_image(path: Path, shown: str, rig, field: str, *, max_pixels: int | None = None) -> None:
    """Refuse (413) an image whose header claims more pixels than ``rig`` takes (or than
    ``max_pixels``, for a photo from any camera).

    Only the header is read. Other faults of the image (not an image, another size than
    the rig's) are left to :func:`capture.load_frameset`, which names them (422).
    """
    from capture._imageheader import read_header

    width, height = rig.image_size if rig is not None else (max_pixels, 1)
    size = path.stat().st_size
    with open(path, "rb") as fh:

        def read(offset, n):
            fh.seek(offset)
            return fh.read(n)

        try:
            header = read_header(read, size, shown)
            claim = (header.width, header.height)
        except ValueError:
            claim = _png_claim(path)  # the header reader refuses huge claims itself
            if claim is None:
                return
    if claim[0] * claim[1] > width * height:
        raise ApiError(
            413,
            "image_too_large",
            f"image {shown} claims {claim[0]}x{claim[1]} pixels; "
            + (
                f"rig {rig.name!r} takes {width}x{height}"
                if rig is not None
                else f"at most {max_pixels} pixels are read"
            ),
            field,
        )


@contextlib.contextmanager
def private_folder():
    """A new 0700 temporary folder, removed with everything in it on exit."""
    folder = Path(tempfile.mkdtemp(prefix="facebooth-upload-"))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def write_parts(folder: Path, manifest, frames, rig) -> Path:
    """Write a multipart frame set (``manifest``, ``frames``: file-like uploads) to ``folder``."""
    max_image, max_frames, max_manifest = _limits()
    if manifest is None:
        raise ApiError(400, "bad_request", f"the frame set needs its {MANIFEST} part", "frameset")
    frames = list(frames or ())
    if not frames:
        raise ApiError(400, "bad_request", "the frame set has no frames parts", "frames")
    if len(frames) > max_frames + 1:
        raise ApiError(
            413, "too_large", f"{len(frames)} frames parts; at most {max_frames + 1}", "frames"
        )
    _copy(manifest.file, folder / MANIFEST, max_manifest, MANIFEST, "frameset")
    for part in frames:
        name = _plain_name(part.filename, "frames")
        if name == MANIFEST or (folder / name).exists():
            raise ApiError(400, "bad_request", f"frames part {name!r} appears twice", "frames")
        _copy(part.file, folder / name, max_image, f"frame image {name}", "frames")
        check_image(folder / name, name, rig, "frames")
    return folder


def write_archive(folder: Path, archive, rig) -> Path:
    """Extract a frame-set zip (a file-like upload) to ``folder``, bounded, names checked.

    The zip holds ``frameset.json`` and the images at its top, or all in one folder;
    nothing else (no other folders, links or hidden files).
    """
    max_image, max_frames, max_manifest = _limits()
    field = "archive"
    try:
        zf = zipfile.ZipFile(archive.file)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ApiError(400, "bad_request", f"archive is not a zip file ({exc})", field) from None
    with zf:
        entries = [i for i in zf.infolist() if not i.is_dir()]
        if len(entries) > max_frames + 2:
            raise ApiError(
                413,
                "too_large",
                f"archive holds {len(entries)} files; at most {max_frames + 2}",
                field,
            )
        parts = [PurePosixPath(i.filename).parts for i in entries]
        prefixes = {p[:-1] for p in parts}
        if len(prefixes) != 1 or len(next(iter(prefixes), ())) > 1:
            raise ApiError(
                400,
                "bad_request",
                "archive must hold frameset.json and its images at its top or in one folder",
                field,
            )
        names = [_plain_name(p[-1], field) for p in parts]
        if MANIFEST not in names:
            raise ApiError(400, "bad_request", f"archive holds no {MANIFEST}", field)
        if len(set(names)) != len(names):
            raise ApiError(400, "bad_request", "archive holds a file name twice", field)
        for info, name in zip(entries, names, strict=True):
            if stat.S_ISLNK(info.external_attr >> 16):
                raise ApiError(400, "bad_request", f"archive entry {name!r} is a link", field)
            limit = max_manifest if name == MANIFEST else max_image
            if info.file_size > limit:
                raise ApiError(
                    413,
                    "too_large",
                    f"archive entry {name!r} is {info.file_size} bytes; at most {limit}",
                    field,
                )
            try:
                with zf.open(info) as source:
                    _copy(source, folder / name, limit, f"archive entry {name!r}", field)
            except (
                zipfile.BadZipFile,
                OSError,
                ValueError,
                EOFError,
                RuntimeError,
                NotImplementedError,
            ) as exc:
                raise ApiError(
                    400, "bad_request", f"archive entry {name!r} cannot be read ({exc})", field
                ) from None
            if name != MANIFEST:
                check_image(folder / name, name, rig, field)
    return folder


def write_image(folder: Path, image, field: str = "image") -> Path:
    """Write one uploaded photo to ``folder``, refusing (413) more than MAX_IMAGE_PIXELS."""
    from capture import MAX_IMAGE_PIXELS

    max_image, _, _ = _limits()
    if image is None:
        raise ApiError(400, "bad_request", "the request needs an image part", field)
    path = folder / "photo"
    _copy(image.file, path, max_image, "the image", field)
    check_image(path, image.filename or "photo", None, field, max_pixels=MAX_IMAGE_PIXELS)
    return path
