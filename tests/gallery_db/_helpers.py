"""Builders of test captures and templates."""

from __future__ import annotations

import hashlib

import numpy as np

from gallery_db import CaptureData, TemplateData

KIND, VERSION, DIMS = "normals", "pca-lda-1", 16


def vector(rng, dims=DIMS):
    return rng.standard_normal(dims).astype(np.float32)


def capture(rng, tag, *, rig="rig-a", templates=None, **kw):
    if templates is None:
        templates = [TemplateData(KIND, VERSION, vector(rng))]
    return CaptureData(
        content_hash=hashlib.sha256(tag.encode()).hexdigest(),
        rig=rig,
        templates=templates,
        **kw,
    )
