"""``facebooth reconstruct FRAMESET --calibration CAL --out DIR``: EBPS normals of a frame set.

Subtracts the dark frame and looks every pixel up in the calibration's signature table:
writes ``normals.npz`` (normals, albedo, residual, masks), ``normals.png`` (x, y in
[-1, 1] and z in [0, 1] to 0..255), ``albedo.png``, ``residual.png`` and ``report.json``
(timings and quality figures).
"""

from __future__ import annotations

from facebooth._output import add_json_flag, emit


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="EBPS normals, albedo and residual of a frame set", description=__doc__
    )
    p.add_argument("frameset", help="frame-set folder")
    p.add_argument("--calibration", required=True, help="calibration folder (facebooth calibrate)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--refine",
        choices=("affine", "gauss-newton", "none"),
        default="affine",
        help="refinement on the fitted model (default affine)",
    )
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args):
    from capture import load_frameset
    from facebooth._calibration_io import load_calibration
    from facebooth._pipeline import reconstruct_frameset, write_reconstruction

    fs = load_frameset(args.frameset)
    cal = load_calibration(
        args.calibration, rig=fs.rig, n_lights=fs.frames.shape[0], light_ids=fs.light_ids
    )
    result = reconstruct_frameset(fs, cal, refine=args.refine)
    report = write_reconstruction(
        result,
        args.out,
        extra={"frameset": str(args.frameset), "calibration": str(args.calibration)},
    )
    q = result.quality
    summary = (
        f"{q['valid_pixels']} pixels with normals, {q['marked_pixels']} marked; "
        f"EBPS {result.timings_s['ebps'] * 1000:.1f} ms; outputs in {args.out}"
    )
    emit(args, report, summary)
