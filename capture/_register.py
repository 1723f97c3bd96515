"""Motion registration of the lit frames of a walker, despite each being lit differently.

The booth fires its lights ~10 ms apart while the person walks, so the subject moves by a
few pixels and comes closer by about 1 % between frames. For a rigid subject moving a few
millimetres, the image motion is a similarity: translation plus the scale change of
coming closer, and perhaps a small rotation. Each frame is lit from a different side, so
plain intensity alignment is pulled toward matching the shading rather than the
geometry: the nose's bright side moves from left to right between frames.

What we chose, and why
----------------------
We align the *finest detail* of each frame (``"highpass"``): the frame minus its
Gaussian blur at sigma 0.7 px, divided by its own mean magnitude. Shading, the light's
power and its inverse-square fall-off vary on the scale of the face's curvature and
are removed by the high-pass, the division removes the light's gain; what is left is
fine albedo texture (brows, lashes, hair, skin marks) and sharp outlines, which every
light shows alike, weighted by how brightly the frame shows them. A Huber weight lets
this consistent structure outvote what still changes (cast-shadow edges, the
terminator). We measured the alternatives on synthetic walkers (frames lit from four
corners, RMS warp error over the face for frames registered one by one): this feature
0.32 px; the log-image high-pass (``"log-highpass"``), which also amplifies the detail
of shadowed, noisy regions where the lights differ most, 0.5-0.9 px; unit gradient
orientations of the log image (``"gradient-orientation"``), which flip on shading
edges between opposite lights, several pixels on the opposite-lit frame; plain
intensity (``"intensity"``, the baseline) several pixels on most frames. We did not use
ECC (``cv2.findTransformECC``): it has no similarity model (affine adds shear and
anisotropic scale the data constrain poorly) and its full-image iterations are slower;
phase correlation gives translation only.

A frame lit from the side opposite the reference's light shares the least structure
with it and is the least reliable on its own. Over the ~40 ms of a pass a walker moves at
a nearly constant velocity, so by default (``model="constant-velocity"``) the per-frame
estimates are combined into one velocity (scale rate, translation rate, rotation rate),
weighted by elapsed time, with frames that disagree dropped; this also gives the warp of
the dark frame, taken last, so that the ambient subtraction does not leave a moved
ambient image at the silhouette.

The solver is an inverse-compositional Lucas-Kanade (Baker and Matthews 2004) of a
4-parameter similarity (scale, rotation, translation), coarse to fine over a Gaussian
pyramid (3 levels at 640x480; deeper pyramids let the shading dominate), in float32,
on the 15 % of the reference's pixels with the strongest feature gradient (flat pixels
add nothing to the normal equations), sampled with ``cv2.remap``: ~15-40 ms per
640x480 frame on one core (the accuracy is the same as with all pixels).

Warps map *reference* pixel coordinates (column, row) to the pixel coordinates of the
frame (the same convention as ``cv2.warpAffine(..., flags=WARP_INVERSE_MAP)``):
``frame_k[warp_k(p)]`` shows what ``reference[p]`` shows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from _checks import check_array, check_mask, check_option
from capture._frameset import FrameSet
from capture._sampling import remap_points

REGISTRATION_METHODS = ("highpass", "log-highpass", "gradient-orientation", "intensity")
MOTION_MODELS = ("constant-velocity", "independent")
HIGHPASS_SIGMA = 1.5
FINE_SIGMA = 0.7
INTERPOLATIONS = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}
REGISTRATION_META_KEY = "registration"
# The solver samples its N points as rows of this many (N is padded to whole rows).
_SAMPLE_WIDTH = 2048


@dataclass(frozen=True, eq=False)
class Registration:
    """The warps that bring every frame onto the reference frame.

    Attributes
    ----------
    warps : ndarray of shape (n_frames, 2, 3)
        Affine maps from reference pixel coordinates (column, row) to frame pixel
        coordinates; ``warps[reference]`` is the identity.
    reference : int
        Index of the reference frame.
    shape : tuple of int
        Image size (H, W) the warps apply to.
    method : str
        The alignment feature used (one of ``REGISTRATION_METHODS``).
    residual_before : ndarray of shape (n_frames,)
        Robust RMS feature difference to the reference before alignment (0 for the
        reference).
    residual_after : ndarray of shape (n_frames,)
        The same after alignment.
    iterations : ndarray of shape (n_frames,) of int
        Gauss-Newton iterations summed over the pyramid levels.
    converged : ndarray of shape (n_frames,) of bool
        Whether the last level's update fell below the tolerance.
    overlap : ndarray of shape (n_frames,)
        Fraction of the reference's (masked) pixels that the warped frame covers.
    dark_warp : ndarray of shape (2, 3) or None
        The dark frame's warp, extrapolated in time by the constant-velocity model.
    meta : dict
        Pyramid levels, motion model, velocity, free per-frame warps.
    """

    warps: np.ndarray
    reference: int
    shape: tuple
    method: str
    residual_before: np.ndarray
    residual_after: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    overlap: np.ndarray
    dark_warp: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.warps.shape[0]

    @property
    def scale(self) -> np.ndarray:
        """Scale of each frame relative to the reference, shape (n_frames,)."""
        a = self.warps[:, :, :2]
        return np.sqrt(np.abs(np.linalg.det(a)))

    @property
    def rotation_deg(self) -> np.ndarray:
        """Rotation of each frame's warp in degrees, shape (n_frames,)."""
        return np.degrees(np.arctan2(self.warps[:, 1, 0], self.warps[:, 0, 0]))

    def displacement(self, point=None) -> np.ndarray:
        """Image displacement (columns, rows) of ``point`` in each frame, shape (n_frames, 2).

        ``point`` is (column, row) in the reference; default the image centre.
        """
        h, w = self.shape
        p = np.array([(w - 1) / 2.0, (h - 1) / 2.0] if point is None else point, dtype=float)
        moved = self.warps[:, :, :2] @ p + self.warps[:, :, 2]
        return moved - p[None]

    def coverage(self) -> np.ndarray:
        """Reference pixels of shape (H, W) that every frame sees after warping."""
        h, w = self.shape
        cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        ok = np.ones((h, w), dtype=bool)
        for m in self.warps:
            c = m[0, 0] * cols + m[0, 1] * rows + m[0, 2]
            r = m[1, 0] * cols + m[1, 1] * rows + m[1, 2]
            ok &= (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1)
        return ok

    def to_dict(self) -> dict:
        """A JSON-serialisable summary (the warps and the residual figures)."""
        return {
            "method": self.method,
            "reference": int(self.reference),
            "warps": self.warps.tolist(),
            "scale": self.scale.tolist(),
            "rotation_deg": self.rotation_deg.tolist(),
            "displacement_px": self.displacement().tolist(),
            "residual_before": self.residual_before.tolist(),
            "residual_after": self.residual_after.tolist(),
            "iterations": self.iterations.tolist(),
            "converged": self.converged.tolist(),
            "overlap": self.overlap.tolist(),
        }


# -- features ------------------------------------------------------------------------------
def _features(image: np.ndarray, method: str, floor: float) -> np.ndarray:
    """Alignment channels of one (pyramid level of a) frame, shape (C, h, w), float32."""
    if method == "intensity":
        return image[None].astype(np.float32, copy=False)
    if method == "highpass":
        # Fine detail (difference of the frame and its blur), in units of its own mean
        # magnitude so that the light's power does not matter.
        detail = image - cv2.GaussianBlur(image, (0, 0), FINE_SIGMA)
        scale = np.float32(float(np.mean(np.abs(detail))) + 1e-12)
        return (detail / scale)[None]
    logi = np.log(image + np.float32(floor))
    if method == "log-highpass":
        # Detail of the log image at the scale of albedo texture; shading, light power
        # and fall-off vary slowly and are removed by the high-pass.
        return (logi - cv2.GaussianBlur(logi, (0, 0), HIGHPASS_SIGMA))[None]
    logi = cv2.GaussianBlur(logi, (0, 0), 1.0)
    gx = cv2.Sobel(logi, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(logi, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    mag2 = gx * gx + gy * gy
    # The orientation is normalised to unit length where the gradient is well above the
    # noise (tau), and fades to zero on flat, noisy regions.
    tau2 = np.float32(max(float(np.percentile(mag2, 90.0)), 1e-12))
    inv = 1.0 / np.sqrt(mag2 + tau2)
    return np.stack([gx * inv, gy * inv])


def _normalise_intensity(feat: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Zero-mean, unit-variance (weighted) channels: the gain-and-bias-free baseline."""
    w = weight / max(float(weight.sum()), 1e-12)
    out = np.empty_like(feat)
    for c in range(feat.shape[0]):
        mu = float(np.sum(feat[c] * w))
        sd = float(np.sqrt(np.sum((feat[c] - mu) ** 2 * w)))
        out[c] = (feat[c] - mu) / max(sd, 1e-12)
    return out


def _pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    pyr = [image]
    for _ in range(levels - 1):
        pyr.append(cv2.pyrDown(pyr[-1]))
    return pyr


def _level_matrix(level: int) -> np.ndarray:
    s = 2.0**-level
    return np.diag([s, s, 1.0])


# -- the solver ----------------------------------------------------------------------------
@dataclass
class _LevelData:
    """The reference at one pyramid level, restricted to its informative pixels."""

    template: np.ndarray  # (C, N) feature values at the selected pixels
    sd: np.ndarray  # (C, N, 4) steepest-descent rows
    cols: np.ndarray  # (N,) float32 pixel columns
    rows: np.ndarray  # (N,) float32 pixel rows
    weight: np.ndarray  # (N,) mask weight
    centre: tuple
    size: tuple  # (h, w) of the level
    total_weight: float


def _level_data(feat, base_w, keep_fraction) -> _LevelData:
    c_, hh, ww = feat.shape
    centre = ((ww - 1) / 2.0, (hh - 1) / 2.0)
    gx = np.stack([cv2.Sobel(feat[c], cv2.CV_32F, 1, 0, ksize=3, scale=0.125) for c in range(c_)])
    gy = np.stack([cv2.Sobel(feat[c], cv2.CV_32F, 0, 1, ksize=3, scale=0.125) for c in range(c_)])
    strength = np.sum(gx * gx + gy * gy, axis=0)
    # Border pixels have one-sided gradients: leave them out.
    inner = np.zeros((hh, ww), dtype=bool)
    inner[2:-2, 2:-2] = True
    cand = inner & (base_w > 0)
    if not np.any(cand):
        raise ValueError("mask must select pixels away from the image border; it selects none")
    # Selective inverse compositional: the pixels with the strongest template gradient
    # carry nearly all the information (flat pixels contribute nothing to H).
    if keep_fraction < 1.0 and cand.sum() > 4000:
        thr = np.quantile(strength[cand], 1.0 - keep_fraction)
        cand &= strength >= thr
    rr, cc = np.nonzero(cand)
    # Pad the point list to whole rows of the sampler (padding points have weight 0).
    pad = (-rr.size) % _SAMPLE_WIDTH
    weight = np.concatenate([base_w[rr, cc], np.zeros(pad, np.float32)]).astype(np.float32)
    rr = np.concatenate([rr, np.full(pad, rr[0])])
    cc = np.concatenate([cc, np.full(pad, cc[0])])
    xs = cc.astype(np.float32) - np.float32(centre[0])
    ys = rr.astype(np.float32) - np.float32(centre[1])
    gxs = gx[:, rr, cc]
    gys = gy[:, rr, cc]
    sd = np.stack([gxs * xs + gys * ys, -gxs * ys + gys * xs, gxs, gys], axis=-1)
    return _LevelData(
        template=feat[:, rr, cc],
        sd=np.ascontiguousarray(sd, dtype=np.float32),
        cols=cc.astype(np.float32),
        rows=rr.astype(np.float32),
        weight=weight,
        centre=centre,
        size=(hh, ww),
        total_weight=float(weight.sum()),
    )


def _align_level(ref: _LevelData, image, m0, *, max_iter, tol):
    """Inverse-compositional LK at one level. Returns (3x3 warp, iterations, converged,
    robust rms residual, overlap)."""
    c_ = ref.template.shape[0]
    hh, ww = ref.size
    m = m0.copy()
    converged = False
    it = 0
    rms = np.nan
    overlap = 0.0
    k2 = None
    cx, cy = ref.centre
    sd_flat = ref.sd.reshape(-1, 4)  # (C*N, 4)
    for step_no in range(1, max_iter + 1):
        it = step_no
        mf = m.astype(np.float32)
        mx = mf[0, 0] * ref.cols + mf[0, 1] * ref.rows + mf[0, 2]
        my = mf[1, 0] * ref.cols + mf[1, 1] * ref.rows + mf[1, 2]
        inside = (mx >= 0) & (mx <= ww - 1) & (my >= 0) & (my <= hh - 1)
        samples = [
            remap_points(
                image[c], mx, my, border_mode=cv2.BORDER_REPLICATE, row_width=_SAMPLE_WIDTH
            )
            for c in range(c_)
        ]
        err = np.stack(samples) - ref.template
        err2 = np.einsum("cn,cn->n", err, err)
        valid_w = ref.weight * inside
        if k2 is None:
            # Huber threshold from the robust spread of the first residual.
            k2 = max(
                4.0 * float(np.median(err2[valid_w > 0])) if np.any(valid_w > 0) else 1.0, 1e-12
            )
        huber = np.sqrt(
            np.minimum(np.float32(1.0), np.float32(k2) / np.maximum(err2, np.float32(1e-30)))
        )
        rw = valid_w * huber
        rw_sum = float(rw.sum())
        overlap = float(valid_w.sum()) / max(ref.total_weight, 1e-12)
        rms = float(np.sqrt(float(rw @ err2) / max(rw_sum, 1e-12)))
        # Gauss-Newton: (sum_c SD_c^T W SD_c) dp = sum_c SD_c^T W e_c.
        rw_all = np.tile(rw, c_)
        wsd = sd_flat * rw_all[:, None]
        hess = (sd_flat.T @ wsd).astype(np.float64)
        rhs = (wsd.T @ err.ravel()).astype(np.float64)
        try:
            dp = np.linalg.solve(hess, rhs)
        except np.linalg.LinAlgError:
            raise ValueError(
                "registration failed: the reference holds too little structure to align "
                "(singular normal equations); check the mask"
            ) from None
        a, b, tx, ty = dp
        # The increment as a similarity about ``centre``, in pixel coordinates.
        inc = np.array(
            [
                [1.0 + a, -b, tx + cx - (1.0 + a) * cx + b * cy],
                [b, 1.0 + a, ty + cy - b * cx - (1.0 + a) * cy],
                [0.0, 0.0, 1.0],
            ]
        )
        m = m @ np.linalg.inv(inc)
        # Largest displacement of the increment over the level, in pixels.
        step = float(np.hypot(tx, ty) + (abs(a) + abs(b)) * max(cx, cy))
        if step < tol:
            converged = True
            break
    return m, it, converged, rms, overlap


def flash_lit_mask(frames, dark, *, fraction: float = 0.1, shrink_px: int = 3) -> np.ndarray:
    """Pixels of shape (H, W) where the booth's flashes add light to the mean frame.

    The booth's near lights fall off with distance, so the subject is bright in
    ``frames - dark`` and a background lit by the room alone is not. The region is where
    the median over frames of ``frames - dark`` is above ``fraction`` of the 99th
    percentile of its mean, shrunk by ``shrink_px`` pixels (the walker moves between the
    frames and the dark frame, so the silhouette's band is unreliable).

    Parameters
    ----------
    frames : ndarray of shape (n_frames, H, W)
    dark : ndarray of shape (H, W)
    """
    arr = check_array("frames", frames, ndim=3)
    d = check_array("dark", dark, shape=arr.shape[1:])
    flash = arr - d[None]
    top = float(np.percentile(flash.mean(axis=0), 99.0))
    if not top > 0:
        raise ValueError("frames add no light to the dark frame: did the flashes fire?")
    # Lit by the flash in the mean and in the reference-like majority of frames.
    lit = (np.median(flash, axis=0) > fraction * top).astype(np.uint8)
    size = 2 * int(shrink_px) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    return cv2.erode(lit, kernel) > 0


def register_frames(
    frames,
    *,
    reference: int = 0,
    mask="auto",
    method: str = "highpass",
    model: str = "constant-velocity",
    timestamps=None,
    dark_timestamp=None,
    levels: int | None = None,
    finest_level: int = 0,
    max_iter: int = 20,
    tol: float = 0.05,
    keep_fraction: float = 0.15,
) -> Registration:
    """Find the similarity warps that bring every lit frame onto the reference frame.

    Parameters
    ----------
    frames : ndarray of shape (n_frames, H, W) or FrameSet
        Lit frames (linear intensities, each lit from a different side). Raw frames
        (ambient light included) or ambient-free ones both work; raw frames are better
        when the dark frame must be aligned too (see ``dark_timestamp``). A FrameSet
        also supplies ``timestamps`` and ``dark_timestamp``.
    reference : int
        Index of the frame the others are aligned to (for the synthetic booth's ground
        truth, frame 0).
    mask : ndarray of shape (H, W) of bool, or {"auto", "flash-lit", "all"}
        Reference pixels to align on (e.g. the face crop). ``"flash-lit"``: where the
        booth's flashes add light (:func:`flash_lit_mask`), which leaves out whatever
        only the room lights (a static background that would pin the warp to the
        identity); needs a FrameSet with a dark frame. ``"auto"`` (default):
        ``"flash-lit"`` for a FrameSet with a dark frame, all pixels otherwise. The
        choice is recorded in ``meta["mask"]``.
    method : {"highpass", "log-highpass", "gradient-orientation", "intensity"}
        Alignment feature, compared in the module docstring. ``"highpass"`` (default):
        the frame minus its Gaussian blur (sigma 0.7 px) over its mean magnitude: the
        finest texture and edges, which every light shows alike. ``"intensity"`` (the
        frames normalised for gain and bias, which the change of light misleads) is
        the baseline.
    model : {"constant-velocity", "independent"}
        ``"independent"``: one similarity per frame. ``"constant-velocity"`` (default,
        at least 3 frames): over the ~40 ms of the flashes frame ``k`` at time ``t_k``
        is ``p -> s_k (p - c + u_k t) + c`` with ``1/s_k = 1 - g u_k``, ``u_k = t_k -
        t_ref``, plus a rotation rate: four parameters fitted robustly to the per-frame
        estimates (weighted by elapsed time, outlying frames dropped), which averages
        out each frame's light-dependent errors and gives the dark frame's warp.
    timestamps : ndarray of shape (n_frames,), optional
        Frame times in seconds; default the FrameSet's, else equally spaced.
    dark_timestamp : float, optional
        Time of the dark frame; with ``model="constant-velocity"`` its warp is
        extrapolated (``Registration.dark_warp``), so that :func:`apply_registration`
        can align the dark frame before the ambient subtraction.
    levels : int, optional
        Pyramid levels; default such that the coarsest level is at least 96 pixels on
        its short side (3 at 640x480). Deeper pyramids let the shading dominate.
    finest_level : int
        Stop at this pyramid level (0 = full resolution).
    max_iter : int
        Gauss-Newton iterations per level.
    tol : float
        Stop a level when the update moves no pixel by more than ``tol`` pixels (of that
        level).
    keep_fraction : float
        Fraction of the reference's pixels used per level: those with the strongest
        feature gradient (selective inverse compositional; flat pixels add nothing).

    Returns
    -------
    Registration
        Warps of shape (n_frames, 2, 3), residuals, iterations, overlap; with the
        constant-velocity model also, in ``meta``, the free per-frame warps, the
        velocity, the frames kept in its fit and each free warp's distance from the
        model (``"free_warps"``, ``"velocity"``, ``"frames_in_fit"``,
        ``"model_deviation_px"``, at the image corners).

    Notes
    -----
    The per-frame model is a similarity ``p -> s R (p - c) + c + t`` (``c`` the image
    centre), estimated by inverse-compositional Lucas-Kanade with Huber weights, coarse
    to fine, in float32 (subpixel); see :func:`_register_in_time_order` for the order.
    """
    fs, frames, timestamps, dark_timestamp = _unpack_frameset(frames, timestamps, dark_timestamp)
    arr = _check_frames(frames, reference=reference, method=method, model=model)
    n, h, w = arr.shape
    times, unit = _frame_times(timestamps, n)
    region, mask_kind = _alignment_region(mask, fs, arr)
    arr = _flash_light(arr, fs)
    levels = _check_solver_options(levels, finest_level, max_iter, tol, keep_fraction, (h, w))
    floor = _log_floor(arr[reference], region)
    pyramids = [_pyramid(arr[k], levels) for k in range(n)]
    ref_levels = _reference_levels(
        pyramids[reference], region, method, floor, range(finest_level, levels), keep_fraction
    )
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    solver = {"method": method, "floor": floor, "max_iter": max_iter, "tol": tol}
    u = times - times[reference]
    warps, figures = _register_in_time_order(pyramids, ref_levels, u, reference, centre, **solver)
    meta = {
        "mask": mask_kind,
        "mask_fraction": float(region.mean()),
        "levels": int(levels),
        "finest_level": int(finest_level),
        "model": model,
        "time_unit": unit,
    }
    dark_warp = None
    if model == "constant-velocity":
        u_dark = None if dark_timestamp is None else float(dark_timestamp) - times[reference]
        warps, dark_warp, fit_meta = _constant_velocity_warps(warps, u, reference, centre, u_dark)
        meta.update(fit_meta)
    return Registration(
        warps=warps[:, :2],
        reference=int(reference),
        shape=(h, w),
        method=method,
        dark_warp=dark_warp,
        meta=meta,
        **figures,
    )


def _unpack_frameset(frames, timestamps, dark_timestamp):
    """The FrameSet (or None), its frames and, unless given, its times.

    Returns (fs, frames, timestamps, dark_timestamp); the dark frame's time is only
    taken from a FrameSet that holds a dark frame.
    """
    fs = frames if isinstance(frames, FrameSet) else None
    if fs is not None:
        frames = fs.frames
        if timestamps is None:
            timestamps = fs.timestamps
        if dark_timestamp is None and fs.dark is not None:
            dark_timestamp = fs.dark_timestamp
    return fs, frames, timestamps, dark_timestamp


def _check_frames(frames, *, reference, method, model) -> np.ndarray:
    """The frames (n_frames, H, W) checked against the method, model and reference."""
    arr = check_array("frames", frames, ndim=3, finite=True)
    if arr.shape[0] < 2:
        raise ValueError(f"frames must hold at least 2 frames to register; got {arr.shape[0]}")
    check_option("method", method, REGISTRATION_METHODS)
    check_option("model", model, MOTION_MODELS)
    n = arr.shape[0]
    if model == "constant-velocity" and n < 3:
        raise ValueError(
            f"model='constant-velocity' needs at least 3 frames; got {n} (use 'independent')"
        )
    if isinstance(reference, bool) or not isinstance(reference, int | np.integer):
        raise ValueError(f"reference must be a frame index; got {reference!r}")
    if not 0 <= reference < n:
        raise ValueError(f"reference must be a frame index in [0, {n - 1}]; got {reference}")
    return arr


def _frame_times(timestamps, n: int):
    """Frame times (n,) and their unit: the timestamps in seconds, else frame numbers."""
    if timestamps is None:
        return np.arange(n, dtype=np.float64), "frames"
    times = check_array("timestamps", timestamps, shape=(n,), finite=True, dtype=np.float64)
    if len(np.unique(times)) != n:
        raise ValueError(f"timestamps must be distinct; got {times.tolist()}")
    return times, "s"


def _alignment_region(mask, fs, arr):
    """The reference pixels (H, W) to align on, and how they were chosen.

    Returns (region, kind) with kind "given", "all" or "flash-lit" (see
    :func:`register_frames`'s ``mask``).
    """
    h, w = arr.shape[1:]
    mask_kind = "given"
    if isinstance(mask, str):
        check_option("mask", mask, ("auto", "flash-lit", "all"))
        dark = fs.dark if fs is not None else None
        if mask == "flash-lit" and dark is None:
            raise ValueError("mask='flash-lit' needs a FrameSet with a dark frame")
        if mask == "all" or (mask == "auto" and dark is None):
            mask, mask_kind = None, "all"
        else:
            mask, mask_kind = flash_lit_mask(arr, dark), "flash-lit"
    region = check_mask("mask", mask, (h, w))
    if not region.any():
        raise ValueError("mask must select at least one pixel; it is empty")
    return region, mask_kind


def _flash_light(arr, fs) -> np.ndarray:
    """The float32 frames to align: less the FrameSet's dark frame when it has one."""
    arr = arr.astype(np.float32, copy=False)
    if np.any(arr < 0):
        raise ValueError(
            "frames must be non-negative linear intensities; got values down to "
            f"{float(arr.min()):.4g}"
        )
    if fs is not None and fs.dark is not None:
        # Align on the flash light only: a background lit by the room alone is the same
        # in every frame and in the dark frame, and would pin the warp to the identity.
        # (The dark frame is not aligned yet; that leaves a weak ambient image in a thin
        # band along the silhouette, which the robust weights absorb.)
        arr = np.maximum(arr - fs.dark.astype(np.float32)[None], 0.0)
    return arr


def _check_solver_options(levels, finest_level, max_iter, tol, keep_fraction, shape) -> int:
    """Check the solver's options; returns the pyramid levels (default from ``shape``)."""
    if levels is None:
        levels = 1
        while min(shape) / 2.0**levels >= 96:
            levels += 1
    if not isinstance(levels, int | np.integer) or levels < 1:
        raise ValueError(f"levels must be a positive integer; got {levels!r}")
    if not isinstance(finest_level, int | np.integer) or not 0 <= finest_level < levels:
        raise ValueError(f"finest_level must be in [0, {levels - 1}]; got {finest_level!r}")
    if not max_iter >= 1:
        raise ValueError(f"max_iter must be a positive integer; got {max_iter!r}")
    if not tol > 0:
        raise ValueError(f"tol must be positive; got {tol!r}")
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must be in (0, 1]; got {keep_fraction!r}")
    return levels


def _log_floor(reference_frame, region) -> float:
    """The log features' floor: 5 % of the reference's bright end (99th percentile).

    Noise in the dark then does not turn into strong log gradients.
    """
    return 0.05 * float(np.percentile(reference_frame[region], 99.0)) + 1e-6


def _level_features(image, method, floor, base_w) -> np.ndarray:
    """Alignment channels of one pyramid level (intensity normalised on ``base_w``)."""
    feat = _features(image, method, floor)
    if method == "intensity":
        feat = _normalise_intensity(feat, base_w)
    return feat


def _reference_levels(pyramid, region, method, floor, levels_used, keep_fraction) -> dict:
    """Per pyramid level in ``levels_used``: the reference's (_LevelData, mask weight).

    The features at the informative pixels and their steepest-descent rows.
    """
    mask_pyr = _pyramid(region.astype(np.float32), max(levels_used) + 1)
    ref_levels = {}
    for lev in levels_used:
        base_w = (mask_pyr[lev] > 0.5).astype(np.float32)
        feat = _level_features(pyramid[lev], method, floor, base_w)
        ref_levels[lev] = (_level_data(feat, base_w, keep_fraction), base_w)
    return ref_levels


def _register_in_time_order(pyramids, ref_levels, u, reference, centre, **options):
    """Register every frame, nearest in time to the reference first.

    Each frame starts from the constant-velocity prediction of those already registered
    (the first from the identity), so that a long pass (large total motion) stays inside
    the basin of convergence. ``u`` (n,) is each frame's time since the reference's.

    Returns
    -------
    warps : ndarray of shape (n, 3, 3)
    figures : dict
        ``residual_before``, ``residual_after``, ``iterations``, ``converged`` and
        ``overlap``, each of shape (n,), as :class:`Registration` holds them.
    """
    n = len(pyramids)
    warps = np.zeros((n, 3, 3))
    figures = {
        "residual_before": np.zeros(n),
        "residual_after": np.zeros(n),
        "iterations": np.zeros(n, dtype=int),
        "converged": np.ones(n, dtype=bool),
        "overlap": np.ones(n),
    }
    warps[reference] = np.eye(3)
    done: list[int] = []
    for k in sorted((k for k in range(n) if k != reference), key=lambda j: abs(u[j])):
        start = _predicted_warp(warps, u, [reference, *done], u[k], centre)
        warps[k], frame_figures = _align_frame(pyramids[k], ref_levels, start, **options)
        for name, value in frame_figures.items():
            figures[name][k] = value
        done.append(k)
    return warps, figures


def _predicted_warp(warps, u, registered, u_k, centre) -> np.ndarray:
    """The 3x3 warp at time ``u_k`` that the frames ``registered`` (reference first) predict.

    The identity when only the reference is registered.
    """
    if len(registered) == 1:
        return np.eye(3)
    stacked = np.stack([warps[j] for j in registered])
    u_done = np.array([u[j] for j in registered])
    vel, _ = _fit_constant_velocity(stacked, u_done, 0, centre)
    return _velocity_warp(vel, u_k, centre)


def _align_frame(pyramid, ref_levels, m_full, *, method, floor, max_iter, tol):
    """Align one frame's pyramid on the reference, coarse to fine, from warp ``m_full``.

    Returns the full-resolution 3x3 warp and the frame's figures (see
    :func:`_register_in_time_order`).
    """
    coarsest = max(ref_levels)
    total_it = 0
    for lev in sorted(ref_levels, reverse=True):
        ref, base_w = ref_levels[lev]
        img = _level_features(pyramid[lev], method, floor, base_w)
        s = _level_matrix(lev)
        m_lev = s @ m_full @ np.linalg.inv(s)
        m_lev, it, conv, rms, ov = _align_level(ref, img, m_lev, max_iter=max_iter, tol=tol)
        if lev == coarsest:
            before = _rms_identity(ref, img)
        total_it += it
        m_full = np.linalg.inv(s) @ m_lev @ s
    figures = {
        "residual_before": before,
        "residual_after": rms,
        "iterations": total_it,
        "converged": conv,
        "overlap": ov,
    }
    return m_full, figures


def _constant_velocity_warps(warps, u, reference, centre, u_dark):
    """The constant-velocity model's warps (n, 3, 3) fitted to the free per-frame warps.

    ``u`` (n,) is each frame's time since the reference's, ``u_dark`` the dark frame's
    (or None). Returns (model warps, the dark frame's (2, 3) warp or None, meta):
    ``meta`` holds the free warps, the velocity, the frames kept in the fit and each
    free warp's distance from the model.
    """
    velocity, used = _fit_constant_velocity(warps, u, reference, centre)
    model_warps = np.stack([_velocity_warp(velocity, uk, centre) for uk in u])
    meta = {
        "free_warps": warps[:, :2].tolist(),
        "velocity": velocity,
        "frames_in_fit": used,
        # How far each frame's own estimate is from the smooth motion: large values on
        # frames kept in the fit mean the walker did not move smoothly.
        "model_deviation_px": _model_deviation(warps, model_warps, centre),
    }
    dark_warp = None if u_dark is None else _velocity_warp(velocity, u_dark, centre)[:2]
    return model_warps, dark_warp, meta


def _velocity_warp(velocity: dict, u: float, centre) -> np.ndarray:
    """The 3x3 warp of the constant-velocity model at elapsed time ``u``."""
    g = velocity["scale_rate"]
    vx, vy = velocity["translation_rate_px"]
    om = velocity["rotation_rate_rad"] * u
    s = 1.0 / (1.0 - g * u)
    c, sn = np.cos(om), np.sin(om)
    a = s * np.array([[c, -sn], [sn, c]])
    cen = np.asarray(centre, dtype=float)
    t = cen - a @ cen + a @ (np.array([vx, vy]) * u)
    out = np.eye(3)
    out[:2, :2] = a
    out[:2, 2] = t
    return out


def _fit_constant_velocity(warps, u, reference, centre, max_dev_px: float = 1.0):
    """Robust fit of the constant-velocity model to per-frame similarity warps.

    Each frame ``k`` gives its own estimate of the rates (scale, translation, rotation)
    divided by ``u_k``; the fit is their least-squares combination weighted by ``u_k^2``
    (a frame far in time measures a rate more precisely), after which a frame whose warp
    disagrees with the fit by more than ``max_dev_px`` at the image's corners is dropped
    and the fit repeated, as long as two frames remain.
    """
    cen = np.asarray(centre, dtype=float)
    idx = [k for k in range(len(u)) if k != reference]
    rates = {}
    for k in idx:
        a = warps[k][:2, :2]
        s = float(np.sqrt(abs(np.linalg.det(a))))
        rot = float(np.arctan2(a[1, 0], a[0, 0]))
        # t = c - A c + A v u  =>  v = A^-1 (t - c + A c) / u
        t = warps[k][:2, 2]
        v = np.linalg.solve(a, t - cen + a @ cen) / u[k]
        rates[k] = np.array([(1.0 - 1.0 / s) / u[k], v[0], v[1], rot / u[k]])
    corners = np.array([[0, 0], [2 * cen[0], 0], [0, 2 * cen[1]], [2 * cen[0], 2 * cen[1]]])
    used = list(idx)
    while True:
        wts = np.array([u[k] ** 2 for k in used])
        est = np.sum([wts[i] * rates[k] for i, k in enumerate(used)], axis=0) / wts.sum()
        velocity = {
            "scale_rate": float(est[0]),
            "translation_rate_px": [float(est[1]), float(est[2])],
            "rotation_rate_rad": float(est[3]),
        }
        devs = {}
        for k in used:
            m = _velocity_warp(velocity, u[k], cen)
            pm = corners @ m[:2, :2].T + m[:2, 2]
            pk = corners @ warps[k][:2, :2].T + warps[k][:2, 2]
            devs[k] = float(np.max(np.linalg.norm(pm - pk, axis=1)))
        worst = max(devs, key=devs.get)
        if devs[worst] <= max_dev_px or len(used) <= 2:
            return velocity, [int(k) for k in used]
        used.remove(worst)


def _model_deviation(warps, model_warps, centre) -> list[float]:
    """Largest distance (pixels, at the image corners) between free and model warps."""
    cen = np.asarray(centre, dtype=float)
    corners = np.array([[0, 0], [2 * cen[0], 0], [0, 2 * cen[1]], [2 * cen[0], 2 * cen[1]]])
    out = []
    for a, b in zip(warps, model_warps, strict=True):
        pa = corners @ a[:2, :2].T + a[:2, 2]
        pb = corners @ b[:2, :2].T + b[:2, 2]
        out.append(float(np.max(np.linalg.norm(pa - pb, axis=1))))
    return out


def _rms_identity(ref: _LevelData, image) -> float:
    """RMS feature difference at the selected pixels without any warp."""
    vals = image[:, ref.rows.astype(int), ref.cols.astype(int)]
    err2 = np.sum((vals - ref.template) ** 2, axis=0)
    return float(np.sqrt(np.sum(err2 * ref.weight) / max(ref.total_weight, 1e-12)))


def irradiance_gains(registration: Registration, light_positions, subject_distance_m=2.0):
    """Per-frame factors undoing the change of irradiance as the walker approaches the lights.

    A walker coming closer by the scale ``s_k`` of frame ``k`` is nearer each near point
    light, which lights it by ``1 / |L_k - P_k|^2``; the factor
    ``|L_k - P_k|^2 / |L_k - P_ref|^2`` brings frame ``k``'s flash light back to what the
    light would give at the reference instant. ``P_ref`` is the point at
    ``subject_distance_m`` on the optical axis, ``P_k = P_ref / s_k`` (the point comes
    closer along its line of sight); lateral motion changes the distances much less and
    is ignored.

    Parameters
    ----------
    registration : Registration
    light_positions : ndarray of shape (n_frames, 3)
        Light of each frame, metres in camera axes (x right, y up, z toward the camera).
    subject_distance_m : float
        Distance of the subject (the factors hardly depend on it).

    Returns
    -------
    ndarray of shape (n_frames,)
        1 for the reference frame.
    """
    lights = check_array(
        "light_positions", light_positions, shape=(registration.n_frames, 3), finite=True
    ).astype(np.float64)
    if not subject_distance_m > 0:
        raise ValueError(f"subject_distance_m must be positive; got {subject_distance_m!r}")
    p_ref = np.array([0.0, 0.0, -float(subject_distance_m)])
    scale = registration.scale / registration.scale[registration.reference]
    gains = np.empty(registration.n_frames)
    for k in range(registration.n_frames):
        p_k = p_ref / scale[k]
        gains[k] = np.sum((lights[k] - p_k) ** 2) / np.sum((lights[k] - p_ref) ** 2)
    return gains


IRRADIANCE_MODES = ("auto", "inverse-square", "none")


def apply_registration(
    frameset_or_frames,
    registration: Registration,
    *,
    interpolation="linear",
    irradiance="auto",
    light_positions=None,
    subject_distance_m: float = 2.0,
):
    """Warp every frame onto the reference frame (and undo the approach to the lights).

    Parameters
    ----------
    frameset_or_frames : FrameSet or ndarray of shape (n_frames, H, W)
        The frames the registration was estimated on (or frames of the same geometry).
    registration : Registration
    interpolation : {"linear", "cubic"}
        Resampling. Cubic keeps fine detail; its small overshoots are clipped at zero.
    irradiance : {"auto", "inverse-square", "none"}
        ``"inverse-square"``: scale each frame's flash light by
        :func:`irradiance_gains` (the walker coming closer by 1 % per frame gets ~2 %
        more light from each flash, which EBPS would read as a brighter light; on
        synthetic walkers this correction lowers the angular error by 3-8 %). The
        ambient part is left alone: with a dark frame, ``g (frame - dark) + dark``.
        ``"auto"``: inverse-square when light positions are known (given, or the
        FrameSet's), none otherwise. What ran is recorded in the FrameSet's meta.
    light_positions : ndarray of shape (n_frames, 3), optional
        Light positions in metres (default: the FrameSet's).
    subject_distance_m : float
        For :func:`irradiance_gains`.

    Returns
    -------
    FrameSet or ndarray of shape (n_frames, H, W)
        The same type as the input. Pixels a frame does not cover are 0 (no light
        measured; see :meth:`Registration.coverage`). A FrameSet's ``meta["registration"]``
        records the warps, figures and irradiance gains; its dark frame is warped with
        ``registration.dark_warp`` (refused when there is none).
    """
    fs = _check_apply_options(frameset_or_frames, registration, interpolation, irradiance)
    arr = _frames_like(registration, fs.frames if fs is not None else frameset_or_frames)
    if light_positions is None and fs is not None:
        light_positions = fs.light_positions
    irradiance, gains = _irradiance_choice(
        registration, irradiance, light_positions, subject_distance_m
    )
    dtype = arr.dtype if arr.dtype.kind == "f" else np.float32
    dark = None
    if fs is not None and fs.dark is not None:
        dark = _warp(fs.dark, registration.dark_warp, registration.shape, interpolation, dtype)
        if interpolation == "cubic":
            np.maximum(dark, 0.0, out=dark)
    out = _warped_frames(arr, registration, gains, dark, interpolation, dtype)
    if fs is None:
        return out
    meta = dict(fs.meta)
    record = registration.to_dict()
    record["interpolation"] = interpolation
    record["coverage_fraction"] = float(registration.coverage().mean())
    record["irradiance"] = irradiance
    record["irradiance_gains"] = gains.tolist()
    if fs.timestamps is not None:
        # Every frame now shows the subject at the reference frame's instant.
        record["timestamps_before"] = fs.timestamps.tolist()
    meta[REGISTRATION_META_KEY] = record
    changes = {"frames": out, "meta": meta}
    if dark is not None:
        changes["dark"] = dark
    return fs.replace(**changes)


def _check_apply_options(frameset_or_frames, registration, interpolation, irradiance):
    """Check :func:`apply_registration`'s options; returns the FrameSet or None."""
    if not isinstance(registration, Registration):
        raise ValueError(f"registration must be a Registration; got {type(registration).__name__}")
    check_option("interpolation", interpolation, tuple(INTERPOLATIONS))
    check_option("irradiance", irradiance, IRRADIANCE_MODES)
    fs = frameset_or_frames if isinstance(frameset_or_frames, FrameSet) else None
    if fs is not None and fs.dark is not None and registration.dark_warp is None:
        raise ValueError(
            "frameset holds a dark frame but the registration has no warp for it; register "
            "the FrameSet itself (its dark_timestamp gives the dark frame's warp) or "
            "subtract the ambient light first"
        )
    return fs


def _frames_like(registration, frames) -> np.ndarray:
    """The frames (n_frames, H, W), checked against the registration's size."""
    arr = check_array("frames", frames, ndim=3)
    if arr.shape[0] != registration.n_frames or arr.shape[1:] != tuple(registration.shape):
        raise ValueError(
            f"frames must have shape ({registration.n_frames}, {registration.shape[0]}, "
            f"{registration.shape[1]}) like the registration; got {arr.shape}"
        )
    return arr


def _irradiance_choice(registration, irradiance, light_positions, subject_distance_m):
    """The irradiance correction that runs ("auto" resolved) and its gains (n_frames,)."""
    if irradiance == "auto":
        irradiance = "none" if light_positions is None else "inverse-square"
    if irradiance == "inverse-square" and light_positions is None:
        raise ValueError(
            "irradiance='inverse-square' needs light_positions (the frame set has none)"
        )
    if irradiance == "inverse-square":
        return irradiance, irradiance_gains(registration, light_positions, subject_distance_m)
    return irradiance, np.ones(registration.n_frames)


def _warp(image, matrix, shape, interpolation, dtype) -> np.ndarray:
    """``image`` warped onto the reference by the (2, 3) ``matrix``; 0 where uncovered."""
    h, w = shape
    return cv2.warpAffine(
        np.ascontiguousarray(image, dtype=dtype),
        matrix,
        (w, h),
        flags=INTERPOLATIONS[interpolation] | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )


def _warped_frames(arr, registration, gains, dark, interpolation, dtype) -> np.ndarray:
    """Every frame warped onto the reference, its flash light scaled by its gain.

    With a (warped) dark frame only the flash light is scaled: ``g (frame - dark) + dark``.
    Cubic overshoots below zero are clipped.
    """
    out = np.empty(arr.shape, dtype=dtype)
    for k in range(arr.shape[0]):
        if k == registration.reference:
            frame = arr[k]
        else:
            frame = _warp(arr[k], registration.warps[k], registration.shape, interpolation, dtype)
        if interpolation == "cubic":
            frame = np.maximum(frame, 0.0)
        if gains[k] != 1.0:
            if dark is not None:
                frame = (gains[k] * (frame - dark) + dark).astype(dtype)
            else:
                frame = (gains[k] * frame).astype(dtype)
        out[k] = frame
    return out
