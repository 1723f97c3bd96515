"""``facebooth reconstruct FRAMESET --calibration CAL --out DIR``: the booth's capture pipeline.

Runs the whole pipeline on one walker's frame set: motion registration of the lit and
dark frames, ambient subtraction, face crop (Haar cascade, or the central bright
component), EBPS normals with the rig's calibration, the weight mask, weighted Poisson
(or Frankot-Chellappa) integration and the scale from the face's width. Writes to DIR:

- ``normals.npz`` (normals, albedo, residual, weight, mask, height_mm, mm_per_pixel,
  crop_box) and ``normals.png``, ``albedo.png``, ``residual.png``, ``weight_mask.png``;
- ``height.npz``, ``height_16bit.png``, ``height_false_colour.png``,
  ``height_relief.png``; ``mesh.ply`` and ``mesh.obj`` (masked pixels, vertex normals
  and albedo colour);
- ``overview.png`` (the frames and every result side by side) and ``report.json``: the
  time of each stage, the crop method and box, the mask fraction, quality figures,
  registration figures and the scale.

All maps are on the crop's grid (its box in the camera image is in the report). A frame
set the pipeline refuses (no dark frame, no face, too dark, too little reliable face)
exits 1 with the stage and the reason.
"""

from __future__ import annotations

from facebooth._command import add_choice, add_command, add_json_flag, emit
from facebooth._errors import CommandError, UsageError


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "reconstruct",
        run,
        "the capture pipeline: normals, weight mask, height map and mesh of a frame set",
        __doc__,
    )
    p.add_argument("frameset", help="frame-set folder")
    p.add_argument("--calibration", required=True, help="calibration folder (facebooth calibrate)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--rig", default=None, help="rig name or file (default: the frame set's rig)")
    p.add_argument(
        "--no-register",
        action="store_true",
        help="skip the motion registration (the subject stood still)",
    )
    add_choice(
        p,
        "--crop",
        ("auto", "haar", "bright"),
        "face crop: Haar cascade with the bright-head fallback (auto), or one of them",
    )
    add_choice(
        p,
        "--integration",
        ("poisson", "frankot_chellappa"),
        "weighted multigrid Poisson (default) or the Frankot-Chellappa FFT baseline",
    )
    add_json_flag(p)


def run(args):
    from capture import load_frameset
    from facebooth.booth._calibration_io import load_calibration
    from facebooth.booth._pipeline import run_pipeline, write_reconstruction
    from facebooth.booth._walker import CaptureRejected, PipelineOptions

    # With --rig the images' size is checked against it from their headers, before decoding.
    rig = _rig(args.rig) if args.rig is not None else None
    fs = load_frameset(args.frameset, rig=rig)
    if rig is None:
        if not fs.rig:
            raise UsageError("the frame set names no rig: give --rig NAME_OR_FILE")
        rig = _rig(fs.rig)
        height, width = fs.frames.shape[1:]
        if (width, height) != tuple(rig.image_size):
            raise ValueError(
                f"frame set {args.frameset} has images of {width}x{height} pixels; its rig "
                f"{rig.name!r} takes {rig.image_size[0]}x{rig.image_size[1]}"
            )
    if fs.rig and rig.name != fs.rig:
        raise UsageError(f"--rig {rig.name!r} is not the frame set's rig {fs.rig!r}")
    cal = load_calibration(
        args.calibration, rig=fs.rig, n_lights=fs.frames.shape[0], light_ids=fs.light_ids
    )
    options = PipelineOptions(
        register=not args.no_register, crop_detector=args.crop, integration=args.integration
    )
    try:
        recon, details = run_pipeline(fs, cal, rig, options)
    except CaptureRejected as exc:
        raise CommandError(f"capture rejected at the {exc.stage} stage: {exc.reason}") from None
    report = write_reconstruction(
        recon,
        details,
        args.out,
        light_ids=fs.light_ids,
        extra={
            "frameset": str(args.frameset),
            "calibration": str(args.calibration),
            "rig": rig.name,
            "options": {
                "register": options.register,
                "crop": options.crop_detector,
                "integration": options.integration,
            },
        },
    )
    t = recon.timings
    crop = details.crop
    summary = (
        f"{crop.method} crop {list(crop.box)}, mask {100 * report['mask_fraction']:.1f} % of the "
        f"box, {recon.mm_per_pixel:.3f} mm/px; "
        + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in t.items())
        + f"; outputs in {args.out}"
    )
    emit(args, report, summary)


def _rig(name):
    from capture import load_rig

    try:
        return load_rig(name)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--rig {name!r}: {exc}") from None
