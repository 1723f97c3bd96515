"""The evidence for the capture-quality limits of ``recognition/_quality.py``.

One JSON line per walker: the figures of :func:`recognition.capture_quality` (coverage
for several candidate face regions), or the pipeline's own refusal::

    PYTHONPATH=$PWD python docs/quality_gates/measure_capture.py good 10,11,12,13,14
    PYTHONPATH=$PWD python docs/quality_gates/measure_capture.py occl,flash,upper,veil,dark 10,11
"""

import json
import sys
import time

import numpy as np

from capture import SyntheticBooth, default_rig
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._services import align
from facebooth.booth._walker import CaptureRejected, reconstruct_walker
from recognition import FaceRegion, capture_quality

RIG = default_rig()
REGIONS = {
    "e55x60c-10": FaceRegion((0, -10), (55, 60)),
    "e45x55c-5": FaceRegion((0, -5), (45, 55)),
    "e50x60c-5": FaceRegion((0, -5), (50, 60)),
    "e40x50c0": FaceRegion((0, 0), (40, 50)),
}


def one(label, fs, cal):
    t0 = time.perf_counter()
    try:
        recon, _ = reconstruct_walker(fs, cal, RIG)
        aligned = align(recon)
    except (CaptureRejected, ValueError) as exc:
        print(json.dumps({"label": label, "rejected": str(exc)}), flush=True)
        return
    row = {"label": label}
    for name, region in REGIONS.items():
        q = capture_quality(aligned, recon.mask, recon.residual, region=region)
        row["cov_" + name] = round(q.coverage, 4)
    row.update(
        mask=round(q.mask_fraction, 4),
        asym=round(q.asymmetry_deg, 3),
        res=round(q.residual, 5),
        secs=round(time.perf_counter() - t0, 1),
    )
    print(json.dumps(row), flush=True)


def main(kinds, seeds):
    cal = calibrate_rig(SyntheticBooth(seed=seeds[0]).render_sphere()[0], RIG)[0]
    for seed in seeds:
        b = SyntheticBooth(seed=seed)
        dim = {f: SyntheticBooth(seed=seed, exposure=3.2 * f) for f in (0.1, 0.05)}
        for subj in range(5 if kinds == ["good"] else 2):
            for sess in (0, 1):
                fs, tr = b.render_walker(subj, sess)
                tag = f"s{seed} p{subj} {sess}"
                if "good" in kinds:
                    one(f"good {tag}", fs, cal)
                if "occl" in kinds:  # a hand over one cheek, a quarter half-width off the midline
                    xs = np.nonzero(tr.face_mask)[1]
                    mid, half = int(np.median(xs)), float(np.percentile(xs, 99) - np.median(xs))
                    for side, sl in (
                        ("left", slice(0, mid - int(0.25 * half))),
                        ("right", slice(mid + int(0.25 * half), None)),
                    ):
                        fr = fs.frames.copy()
                        fr[:, :, sl] = fs.dark[None, :, sl]
                        one(f"occl-{side} {tag}", fs.replace(frames=fr), cal)
                if "flash" in kinds:  # one flash at 70 % of its power
                    fr = fs.frames.astype(np.float64)
                    fr[2] = fs.dark + 0.7 * (fr[2] - fs.dark)
                    one(f"flash L3 x0.7 {tag}", fs.replace(frames=fr.astype(fs.frames.dtype)), cal)
                if "upper" in kinds:  # forehead and eyes covered
                    rows = np.nonzero(tr.face_mask.any(axis=1))[0]
                    cut = int(rows[0] + 0.3 * (rows[-1] - rows[0]))
                    fr = fs.frames.copy()
                    fr[:, :cut] = fs.dark[None, :cut]
                    one(f"upper 0.3 {tag}", fs.replace(frames=fr), cal)
                if "veil" in kinds:  # a coarse dark mesh: 40 % of the face's 8x8 blocks
                    rng = np.random.default_rng([seed, subj, sess])
                    h, w = fs.frames.shape[1:]
                    blocks = rng.random(((h + 7) // 8, (w + 7) // 8)) < 0.4
                    m = np.kron(blocks, np.ones((8, 8), dtype=bool))[:h, :w] & tr.face_mask
                    fr = fs.frames.copy()
                    fr[:, m] = fs.dark[m]
                    one(f"veil 0.4 {tag}", fs.replace(frames=fr), cal)
                if "dark" in kinds:
                    for f, booth in dim.items():
                        one(f"dark x{f} {tag}", booth.render_walker(subj, sess)[0], cal)


if __name__ == "__main__":
    main(sys.argv[1].split(","), [int(s) for s in sys.argv[2].split(",")])
