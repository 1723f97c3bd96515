"""``facebooth identify-image IMAGE``: recognise one ordinary grey photo by the gallery's
illumination cones.

The photo (e.g. a camera frame under a lamp the booth never used) is cropped to the face,
fitted onto each enrolled capture's canonical grid by the pose that brings it nearest that
capture's cone (the candidate's own 3-D surface), and ranked by that distance (lower is
better; the similarity is 1 - distance). The identify event is stored (template kind
"cone"). The decision uses the gallery's stored cone threshold when there is one, else a
default measured on synthetic walkers (``facebooth bench identify-image``).
"""

from __future__ import annotations

from facebooth._command import add_choice, add_command, add_count, add_json_flag, emit
from facebooth.cli._context import add_booth_flags, booth_from_args

ENCODINGS = ("linear", "srgb")


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "identify-image",
        run,
        "identify one grey photo by illumination cones (1:N)",
        __doc__,
    )
    p.add_argument("image", metavar="IMAGE", help="grey image (PNG, PGM or TIFF)")
    add_count(p, "--top", 5, "candidates to list (default 5)")
    add_choice(
        p,
        "--encoding",
        ENCODINGS,
        "pixel encoding: linear (booth frames, raw sensor data; default) or srgb "
        "(ordinary 8-bit camera images)",
    )
    add_choice(
        p,
        "--scale-from",
        ("rig", "box"),
        "starting face scale: the rig's camera at its nominal distance (default) or "
        "the size of the detected face box (photos from another camera)",
    )
    add_choice(
        p,
        "--method",
        ("subspace", "cone"),
        "final distance: to the cone's subspace (default) or to the cone by NNLS",
    )
    add_booth_flags(p)
    add_json_flag(p)


def srgb_to_linear(values):
    """Decode sRGB values in [0, 1] to linear intensities (IEC 61966-2-1)."""
    import numpy as np

    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def run(args) -> int:
    from capture import read_image

    image = read_image(args.image)
    if args.encoding == "srgb":
        image = srgb_to_linear(image)
    with booth_from_args(args, need_models=False) as booth:
        result = booth.identify_image(
            image, top_k=args.top, scale_from_rig=args.scale_from == "rig", method=args.method
        )
    payload = {
        "image": str(args.image),
        "decision": result.decision,
        "distance_threshold": result.threshold,
        "threshold_source": result.threshold_source,
        "template_kind": "cone",
        "template_version": result.version,
        "method": args.method,
        "candidates": [
            {
                "subject": m.subject,
                "distance": m.distance,
                "similarity": m.similarity,
                "template_id": m.template_id,
                "pose": m.pose,
            }
            for m in result.candidates
        ],
        "crop_method": result.crops[0]["method"],
        "crops": list(result.crops),
        "event_id": result.event_id,
    }
    lines = [
        f"{result.decision} (distance threshold {result.threshold:.3f}, "
        f"{result.threshold_source}; face crop: {payload['crop_method']}); candidates:"
    ]
    lines += [
        f"  {i + 1}. {m.subject}  distance {m.distance:.4f}  similarity {m.similarity:.4f}"
        for i, m in enumerate(result.candidates)
    ]
    emit(args, payload, "\n".join(lines))
    return 0
