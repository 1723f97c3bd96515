"""The evidence for the calibration limits of ``facebooth/booth/_calibrate.py``.

Prints :func:`reconstruct.calibration_figures` for good spheres (synthetic booth spheres
over seeds and variants; Seitz's gray sphere and the DiLiGenT ball with their masks, when
the data sets are there) and bad inputs (faces, a dead light, one frame shifted or
blurred, the sphere stretched into an ellipse); the data sets are looked for as the tests
do (``FACEBOOTH_DATA``, else ``shared/datasets`` beside the checkout)::

    PYTHONPATH=$PWD python docs/quality_gates/measure_calibration.py [good] [bad] [real]
"""

import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from capture import SyntheticBooth, default_rig, load_diligent, load_seitz
from capture._ambient import subtract_ambient
from facebooth.evaluate._data import datasets_root
from reconstruct import calibrate_sphere, calibration_figures, find_sphere

RIG = default_rig()
DATA = datasets_root() or Path("../shared/datasets")  # FACEBOOTH_DATA, or shared/ beside


def figures(label, frames, *, focal=RIG.focal_px, pp=RIG.principal_point, mask=None, sat=None):
    t0 = time.perf_counter()
    try:
        o = find_sphere(frames, mask=mask)
        cal = calibrate_sphere(
            frames, center=o.center, radius=o.radius, focal=focal, principal_point=pp,
            saturation=sat,
        )  # fmt: skip
        f = calibration_figures(frames, cal, o.rms, focal=focal, principal_point=pp, saturation=sat)
    except ValueError as exc:
        print(f"{label:30s} error: {exc}")
        return
    print(
        f"{label:30s} r {f.radius_px:6.1f} px, outline {f.outline_rms_px:7.3f} px "
        f"({100 * f.outline_rms_relative:6.3f} %), in frame {f.in_frame}, light level "
        f"{f.light_level.min():.3f}-{f.light_level.max():.3f}, fit {f.fit_residual.min():.4f}-"
        f"{f.fit_residual.max():.4f}, virtual {f.virtual_rms.min():.4f}-{f.virtual_rms.max():.4f}, "
        f"half-sphere {f.half_sphere_deg:6.2f} deg (median {f.half_sphere_median_deg:.2f}) "
        f"[{time.perf_counter() - t0:.1f} s]",
        flush=True,
    )


def ambient_free(fs):
    return subtract_ambient(fs, allow_missing_dark=True)[0].frames


def good():
    for seed in range(8):
        fs, _ = SyntheticBooth(seed=seed).render_sphere()
        figures(f"synthetic seed {seed}", ambient_free(fs), sat=0.98 - float(np.max(fs.dark)))
    variants = (
        (0, {"specular": 0.0}),
        (1, {"radius_m": 0.045}),
        (2, {"radius_m": 0.08}),
        (3, {"distance_m": 1.8}),
        (4, {"ambient": 0.08}),
    )
    for seed, kw in variants:
        fs, _ = SyntheticBooth(seed=seed).render_sphere(**kw)
        figures(f"synthetic {seed} {kw}", ambient_free(fs), sat=0.98 - float(np.max(fs.dark)))


def bad():
    for seed in (0, 1, 2):
        b = SyntheticBooth(seed=seed)
        figures(f"face walker seed {seed}", ambient_free(b.render_walker(0, 0)[0]))
        figures(f"face still seed {seed}", ambient_free(b.render_walker(3, 1, motion=False)[0]))
    for seed in (0, 1):
        fr = ambient_free(SyntheticBooth(seed=seed).render_sphere()[0])
        for k in range(4):
            dead = fr.copy()
            dead[k] = np.random.default_rng(k).normal(0, 0.0015, dead[k].shape)
            figures(f"s{seed} dead light {k + 1}", dead)
        for s in (1, 2, 5, 10):
            moved = fr.copy()
            moved[2] = ndimage.shift(moved[2], (0, s), order=1)
            figures(f"s{seed} L3 shifted {s} px", moved)
        for s in (1, 2, 4):
            blurred = fr.copy()
            blurred[1] = ndimage.gaussian_filter(blurred[1], s)
            figures(f"s{seed} L2 blurred sigma {s}", blurred)
        for zoom in (1.05, 1.15, 1.3):
            wide = ndimage.zoom(fr, (1, 1, zoom), order=1)
            c0 = (wide.shape[2] - fr.shape[2]) // 2
            figures(f"s{seed} ellipse x{zoom}", wide[:, :, c0 : c0 + fr.shape[2]])


def real():
    if (DATA / "seitz_psm").is_dir():
        g = load_seitz(DATA / "seitz_psm", "gray")
        figures("Seitz gray (outline from frames)", g.frames, focal=None, pp=None, sat=0.99)
        figures("Seitz gray (mask)", g.frames, focal=None, pp=None, mask=g.mask, sat=0.99)
    if (DATA / "diligent_ball" / "ballPNG").is_dir():
        d = load_diligent(DATA / "diligent_ball" / "ballPNG")
        figures("DiLiGenT ball (outline from frames)", d.frames, focal=None, pp=None)
        figures("DiLiGenT ball (mask)", d.frames, focal=None, pp=None, mask=d.mask)


if __name__ == "__main__":
    for part in sys.argv[1:] or ["good", "bad", "real"]:
        {"good": good, "bad": bad, "real": real}[part]()
