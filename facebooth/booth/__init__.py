"""The booth as a Python API: the capture pipeline, calibration, enrolment, identification,
verification, identification from a photo, the demo and synthesis. No argparse, no printing.

:class:`Booth` is the entry point: an open gallery with a rig, its calibration and the
active models, and the booth's services as methods.
"""

from facebooth.booth._booth import (
    Booth,
    BoothCapture,
    Enrolment,
    WalkerIdentification,
    open_gallery,
)
from facebooth.booth._inbox import InboxWatcher
from facebooth.booth._walker import CaptureRejected, PipelineOptions, WalkerDetails

__all__ = [
    "Booth",
    "BoothCapture",
    "CaptureRejected",
    "Enrolment",
    "InboxWatcher",
    "PipelineOptions",
    "WalkerDetails",
    "WalkerIdentification",
    "open_gallery",
]
