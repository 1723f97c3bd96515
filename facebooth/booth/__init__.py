"""The booth as a Python API: the capture pipeline, calibration, enrolment, identification,
verification, identification from a photo, the demo and synthesis. No argparse, no printing.

:class:`Booth` is the entry point: an open gallery with a rig, its calibration and the
active models, and the booth's services as methods.
"""

from _checks._lazy import lazy_exports

# Each private module is imported on the first use of one of its names (see _checks._lazy):
# a command pays for the modules it uses only.
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "._booth": ("Booth", "BoothCapture", "Enrolment", "WalkerIdentification", "open_gallery"),
        "._inbox": ("InboxWatcher",),
        "._walker": ("CaptureRejected", "PipelineOptions", "WalkerDetails"),
    },
)
