"""The booth as a Python API: the capture pipeline, calibration, enrolment, identification,
verification, identification from a photo, the demo and synthesis. No argparse, no printing."""
