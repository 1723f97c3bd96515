"""What the booth commands share: the gallery, the rig, the calibration, the models, and
turning one frame-set folder into a reconstruction (or a stored failed-capture event)."""

from __future__ import annotations

from pathlib import Path

from capture import DEFAULT_RIG_NAME, load_frameset, load_rig
from facebooth.booth import _services as _booth
from facebooth.booth._walker import CaptureRejected, PipelineOptions, reconstruct_walker
from facebooth.cli._db import add_db_flag, open_gallery


def add_booth_flags(parser, *, rig: bool = True) -> None:
    add_db_flag(parser)
    if rig:
        parser.add_argument(
            "--rig",
            default=DEFAULT_RIG_NAME,
            help=f"rig name or rig file (default {DEFAULT_RIG_NAME})",
        )
    parser.add_argument("--booth-id", default=None, help="name of this booth (recorded in events)")


class BoothContext:
    """An open gallery with the rig, its active calibration and the active models."""

    def __init__(self, args, *, need_models: bool = True, create: bool = False):
        self.args = args
        self.gallery = open_gallery(args, create=create)
        self.rig = load_rig(getattr(args, "rig", DEFAULT_RIG_NAME))
        self.booth_id = getattr(args, "booth_id", None)
        self._calibration = None
        self.models = _booth.load_models(self.gallery) if need_models else None
        self.options = PipelineOptions()

    @property
    def calibration(self):
        if self._calibration is None:
            self._calibration = _booth.load_calibration(self.gallery, self.rig.name)
        return self._calibration

    def close(self):
        self.gallery.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def reconstruct(self, path, *, subject_id=None, return_aligned=False):
        """Load and reconstruct one frame set; a rejected capture is stored as an event.

        Returns (frameset, reconstruction, details, vector), and the aligned face as a
        fifth item with ``return_aligned`` (aligned once for both). Raises
        :class:`CaptureRejected` (after storing the failed-capture event).
        """
        path = Path(path)
        frameset = load_frameset(path)
        if frameset.rig != self.rig.name:
            reason = f"frame set comes from rig {frameset.rig!r}, this booth's rig is {self.rig.name!r} (use --rig)"
            self._failed(reason, "calibration", frameset, path, subject_id)
            raise CaptureRejected(reason, "calibration")
        calibration, _ = self.calibration
        try:
            recon, details = reconstruct_walker(frameset, calibration, self.rig, self.options)
            aligned = _booth.align(recon) if return_aligned else None
            vector = (
                _booth.face_vector(recon, self.models, aligned=aligned)
                if self.models is not None
                else None
            )
        except CaptureRejected as exc:
            self._failed(exc.reason, exc.stage, frameset, path, subject_id)
            raise
        except ValueError as exc:  # alignment: "no face found" and the like
            self._failed(str(exc), "align", frameset, path, subject_id)
            raise CaptureRejected(str(exc), "align") from None
        if return_aligned:
            return frameset, recon, details, vector, aligned
        return frameset, recon, details, vector

    def _failed(self, reason, stage, frameset, path, subject_id):
        self.gallery.record_failed_capture(
            reason,
            stage=stage,
            capture_hash=_booth.frameset_hash(frameset),
            source_path=str(path),
            booth_id=self.booth_id,
            rig=frameset.rig,
            subject_id=subject_id if subject_id and self.gallery.has_subject(subject_id) else None,
        )
