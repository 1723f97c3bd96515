"""Example-based photometric stereo: sphere calibration and the per-pixel normal look-up.

Saracchini, Stolfi, Leitão, Atkinson, Smith, "Robust 3D face capture using example-based
photometric stereo", Computers in Industry 2013, §5. A reference sphere of known albedo
imaged under the rig's lights gives each light's shading function ``L_i(n)``; a pixel's
normal is the one whose signature ``L(n)/||L(n)||`` is nearest its own ``S/||S||``.

Axis convention: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np

from _checks import check_array, check_mask, check_option, float_dtype
from reconstruct._ebps_kernel import get_threshold_kernel
from reconstruct._nearlight import NearLights, check_depth, near_light_numpy
from reconstruct._shading import _check_degree, fit_shading
from reconstruct._signature import (
    IMPLEMENTATIONS,
    LOOKUP_METHODS,
    REFINE_METHODS,
    SignatureTable,
)
from reconstruct._sphere import find_sphere, sphere_normals, sphere_sample_mask


@dataclass
class Calibration:
    """What the reference sphere teaches about a rig: shading functions and their table.

    Attributes
    ----------
    rig : str
        Name of the rig the calibration was made for.
    degree : int
        Degree ``d`` of the monomial basis.
    coefficients : ndarray of shape (n_lights, n_basis)
        Shading-function coefficients; ``n_basis = (d + 1)**2``.
    table_normals : ndarray of shape (N, 3)
        Normals of the signature table (unit, z > 0).
    table_signatures : ndarray of shape (N, n_lights)
        Unit signatures ``L(n)/||L(n)||`` of the table normals.
    residuals : ndarray of shape (n_lights,)
        RMS residual of each light's shading fit (intensity units of the sphere frames).
    created : str
        ISO-8601 time of the calibration.
    light_ids : tuple of str
        Identifiers of the lights, in the order of the frames (may be empty).
    sphere : dict
        The sphere used: ``center`` (col, row), ``radius``, ``albedo``, ``n_pixels``.
    meta : dict
        Anything else worth keeping (JSON-serialisable).
    """

    rig: str
    degree: int
    coefficients: np.ndarray
    table_normals: np.ndarray
    table_signatures: np.ndarray
    residuals: np.ndarray
    created: str
    light_ids: tuple = ()
    sphere: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    _table: SignatureTable | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.rig, str):
            raise ValueError(f"rig must be a string; got {type(self.rig).__name__}")
        self.degree = _check_degree(self.degree)
        n_basis = (self.degree + 1) ** 2
        self.coefficients = check_array(
            "coefficients", self.coefficients, ndim=2, finite=True, dtype=np.float64
        )
        if self.coefficients.shape[1] != n_basis:
            raise ValueError(
                f"coefficients must have shape (n_lights, {n_basis}) for degree {self.degree}; "
                f"got {self.coefficients.shape}"
            )
        m = self.coefficients.shape[0]
        if m < 3:
            raise ValueError(f"coefficients must describe at least 3 lights; got {m}")
        self.table_normals = check_array(
            "table_normals",
            self.table_normals,
            ndim=2,
            shape=(None, 3),
            finite=True,
            dtype=np.float64,
        )
        self.table_signatures = check_array(
            "table_signatures",
            self.table_signatures,
            ndim=2,
            shape=(None, m),
            finite=True,
            dtype=np.float64,
        )
        if self.table_signatures.shape[0] != self.table_normals.shape[0]:
            raise ValueError(
                f"table_signatures must have {self.table_normals.shape[0]} rows like "
                f"table_normals; got {self.table_signatures.shape[0]}"
            )
        self.residuals = check_array("residuals", self.residuals, shape=(m,), dtype=np.float64)
        self.light_ids = tuple(str(i) for i in self.light_ids)
        if self.light_ids and len(self.light_ids) != m:
            raise ValueError(f"light_ids must name {m} lights; got {len(self.light_ids)}")
        if not isinstance(self.created, str) or not self.created:
            raise ValueError("created must be a non-empty ISO-8601 string")

    @property
    def n_lights(self) -> int:
        return self.coefficients.shape[0]

    @property
    def table(self) -> SignatureTable:
        """The look-up structure over the stored table (built on first use)."""
        if self._table is None:
            t = SignatureTable.from_model(
                self.coefficients, self.degree, normals=self.table_normals
            )
            self._table = t
        return self._table

    def use_table(self, table: SignatureTable) -> None:
        """Look up in ``table`` instead of building the table on first use.

        For a table of this calibration's model kept in a cache (see
        :meth:`SignatureTable.lookup_state`); refuses a table of another model.
        """
        if table.degree != self.degree or not np.array_equal(table.coefficients, self.coefficients):
            raise ValueError(
                "table must tabulate this calibration's shading model; got a table of "
                f"another model (degree {table.degree}, {table.coefficients.shape[0]} lights)"
            )
        self._table = table

    def check_compatible(self, *, rig=None, n_lights=None, light_ids=None) -> None:
        """Refuse frames from another rig or with another light count, clearly."""
        if n_lights is not None and int(n_lights) != self.n_lights:
            raise ValueError(
                f"frames have {n_lights} lights but the calibration was made for "
                f"{self.n_lights} lights (rig {self.rig!r})"
            )
        if rig is not None and self.rig and str(rig) != self.rig:
            raise ValueError(
                f"frames come from rig {rig!r} but the calibration was made for rig {self.rig!r}"
            )
        if light_ids is not None and self.light_ids:
            ids = tuple(str(i) for i in light_ids)
            if ids != self.light_ids:
                raise ValueError(
                    f"frames have lights {list(ids)} but the calibration has {list(self.light_ids)}"
                )


def calibrate_sphere(
    frames,
    *,
    center=None,
    radius=None,
    mask=None,
    fit_mask=None,
    albedo: float = 1.0,
    focal=None,
    principal_point=None,
    degree: int = 6,
    table_size: int = 10000,
    rim: float = 0.04,
    saturation=None,
    dark=None,
    robust: bool = True,
    shadow=0.02,
    rig: str = "",
    light_ids=(),
    meta=None,
):
    """Calibrate the rig's shading functions from frames of the reference sphere.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Sphere images, one per light, dark frame subtracted, linear intensities.
    center, radius : optional
        The sphere's outline ``(cx, cy)`` (column, row) and radius in pixels; found by
        :func:`find_sphere` when omitted.
    mask : ndarray of shape (H, W), optional
        The sphere's silhouette, used to find the outline when ``center`` is omitted.
    fit_mask : ndarray of shape (H, W), optional
        Restrict the fit to these pixels (e.g. one colour of a checkerboard).
    albedo : float
        Albedo of the sphere.
    focal, principal_point : optional
        Pinhole camera (pixels) for perspective sphere normals (see
        :func:`sphere_normals`); orthographic when omitted.
    degree : int
        Degree of the monomial basis (default 6: 49 functions).
    table_size : int
        Number of normals of the signature table.
    rim : float
        Excluded rim band, as a fraction of the radius.
    saturation : float, optional
        Samples at or above this level are left out of their light's fit.
    dark : float, optional
        Pixels at or below this level in every frame are left out.
    robust : bool
        Tukey-reweighted fit (see :func:`fit_shading`).
    shadow : float, optional
        Samples below this fraction of the brightest sample are treated as shadow
        (censored: the model only has to be dark there); ``None`` fits them as plain values.
    rig : str
        Rig name stored in the calibration.
    light_ids : sequence of str
        Light identifiers, in frame order.

    Returns
    -------
    Calibration
    """
    arr = check_array("frames", frames, ndim=3)
    if arr.shape[0] < 3:
        raise ValueError(f"frames must have shape (n_lights >= 3, H, W); got {arr.shape}")
    arr = arr.astype(float_dtype(arr), copy=False)
    if not albedo > 0:
        raise ValueError(f"albedo must be positive; got {albedo}")
    center, radius = _sphere_outline(arr, center, radius, mask)
    pixels, sample_ok = sphere_sample_mask(
        arr, center, radius, rim=rim, saturation=saturation, dark=dark, mask=fit_mask
    )
    normals = sphere_normals(
        arr.shape[1:], center, radius, focal=focal, principal_point=principal_point
    )
    n = normals[pixels]
    obs = arr[:, pixels].astype(np.float64)
    weights = sample_ok[:, pixels].astype(np.float64)
    if shadow is not None and not 0 <= shadow < 1:
        raise ValueError(f"shadow must be a fraction in [0, 1) or None; got {shadow}")
    level = None
    if shadow is not None:
        level = float(shadow) * float(np.percentile(obs[weights > 0], 99.5))
    coefs, resid = fit_shading(
        n, obs, degree=degree, weights=weights, albedo=albedo, robust=robust, shadow=level
    )
    sphere = {
        "center": list(center),
        "radius": radius,
        "albedo": float(albedo),
        "n_pixels": int(pixels.sum()),
        "rim": float(rim),
        "shadow_level": level,
        "focal": None if focal is None else float(focal),
    }
    table = SignatureTable.from_model(coefs, degree, table_size)
    return _new_calibration(table, coefs, degree, resid, rig, light_ids, sphere, meta)


def _sphere_outline(frames, center, radius, mask):
    """The sphere's centre ``(cx, cy)`` and radius: those given, the others found."""
    if center is None or radius is None:
        outline = find_sphere(frames, mask=mask)
        center = outline.center if center is None else center
        radius = outline.radius if radius is None else radius
    return (float(center[0]), float(center[1])), float(radius)


def _new_calibration(table, coefs, degree, resid, rig, light_ids, sphere, meta):
    """The :class:`Calibration` of a fitted model and its table, dated now."""
    cal = Calibration(
        rig=str(rig),
        degree=int(degree),
        coefficients=coefs,
        table_normals=table.normals,
        table_signatures=table.signatures,
        residuals=resid,
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        light_ids=tuple(light_ids),
        sphere=sphere,
        meta=dict(meta or {}),
    )
    cal._table = table
    return cal


@dataclass
class EBPSResult:
    """Per-pixel output of :func:`ebps_normals`.

    Attributes
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals, NaN where undefined (outside the mask, dark, too few lit frames).
    albedo : ndarray of shape (H, W)
        ``||S|| / ||L(n)||`` relative to the sphere's albedo; NaN where undefined.
    residual : ndarray of shape (H, W)
        Match residual ``||s - t(n)||``; NaN where undefined.
    valid : ndarray of shape (H, W) of bool
        Pixels with a normal.
    marked : ndarray of shape (H, W) of bool
        Pixels inside the mask refused a normal: dark in all frames or fewer than three
        lit frames.
    n_lit : ndarray of shape (H, W) of uint8
        Number of frames above the dark threshold (int64 with 256 lights or more).
    dark_threshold : float
        The threshold used.
    method, refine, implementation : str
        What ran.
    """

    normals: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    valid: np.ndarray
    marked: np.ndarray
    n_lit: np.ndarray
    dark_threshold: float
    method: str
    refine: str
    implementation: str


def default_dark_threshold(frames, fraction: float = 0.01) -> float:
    """``fraction`` of the 99.9th percentile of the per-pixel maximum over frames.

    Scales with the frames, so multiplying them by a constant changes no decision.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, ...)
        NaN values are ignored; pixels whose maximum is not finite are left out.
    fraction : float

    Returns
    -------
    float
        0 when no pixel has a finite maximum.

    Notes
    -----
    The percentile is ``np.percentile``'s default (linear interpolation between the
    order statistics of ranks ``floor(v)`` and ``floor(v) + 1``, ``v = 0.999 (P - 1)``
    over the ``P`` finite maxima), computed exactly but without the array of maxima: one
    compiled pass over the frames keeps the ``ceil(N / 1000) + 3`` largest maxima of the
    ``N`` pixels (a bounded min-heap), which hold both order statistics. On a 640x480
    frame of 4 lights this is about 5x faster than ``np.nanmax`` plus ``np.percentile``
    (which alone took 1.3x the time of a Woodham solve). The interpolation is done in float64,
    so float32 frames may differ from ``np.percentile`` by float32 rounding (relative
    1e-7).
    """
    arr = np.asarray(frames)
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    if arr.ndim != 3:
        arr = arr.reshape(arr.shape[0], 1, -1)
    q = 99.9 / 100
    # ranks n - 1 - floor(q (n - 1)) <= (1 - q) n + 2 from the top are needed
    pixels = arr.shape[1] * arr.shape[2]
    heap = np.empty(min(pixels, int(np.ceil((1 - q) * pixels)) + 3), dtype=arr.dtype)
    n = get_threshold_kernel()(arr, heap)
    if n == 0:
        return 0.0
    top = np.sort(heap[: min(n, heap.shape[0])]).astype(np.float64)  # ranks n - len(top)..
    # np.percentile's virtual index, "linear" method (alpha = beta = 1)
    v = n * q + (1 + q * (1 - 1 - 1)) - 1
    lo = int(np.floor(v))
    if v >= n - 1:
        a = b = top[-1]
    else:
        a, b = top[lo - (n - top.shape[0])], top[lo + 1 - (n - top.shape[0])]
    gamma = v - lo
    diff = b - a
    # np.percentile's interpolation, from the nearer end
    p = b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma
    return float(fraction * p)


def _checked_frames(frames, calibration, rig, light_ids, method, refine, implementation):
    """The frames of :func:`ebps_normals`, checked with the calibration and the options."""
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration; got {type(calibration).__name__}")
    arr = check_array("frames", frames, ndim=3)
    calibration.check_compatible(rig=rig, n_lights=arr.shape[0], light_ids=light_ids)
    check_option("method", method, LOOKUP_METHODS)
    check_option("refine", refine, REFINE_METHODS)
    check_option("implementation", implementation, IMPLEMENTATIONS)
    return arr


def _near_params(near_lights, depth, near_mask, refine, region, m):
    """The kernel's near-light parameters and the corrected pixels, or ``(None, None)``."""
    if near_lights is None:
        for name, value in (("depth", depth), ("near_mask", near_mask)):
            if value is not None:
                raise ValueError(f"{name} is only used with near_lights")
        return None, None
    h, w = region.shape
    if not isinstance(near_lights, NearLights):
        raise ValueError(f"near_lights must be a NearLights; got {type(near_lights).__name__}")
    if near_lights.positions.shape[0] != m:
        raise ValueError(f"near_lights must place {m} lights; got {near_lights.positions.shape[0]}")
    if refine != "affine":
        raise ValueError(f"near_lights needs refine='affine'; got {refine!r}")
    if depth is None:
        raise ValueError("near_lights needs depth (metres along the optical axis)")
    corrected = region if near_mask is None else region & check_mask("near_mask", near_mask, (h, w))
    near = near_lights.kernel_params(check_depth(depth, (h, w), corrected))
    if near_mask is not None:
        near["region"] = corrected
    return near, corrected


def _compiled_lookup(arr, calibration, region, dark, min_lit, refine, search, near, dtype):
    """The compiled kernel's look-up; ``(normals, albedo, residual, valid, n_lit)``."""
    frames_in = arr if arr.dtype in (np.float32, np.float64) else arr.astype(dtype)
    out = calibration.table.run_kernel(
        frames_in,
        np.ascontiguousarray(region),
        dark=dark,
        min_lit=min_lit,
        refine=refine,
        search=search,
        near=near,
        out_dtype=dtype,
    )
    return out["normals"], out["albedo"], out["residual"], out["valid"], out["n_lit"]


def _numpy_lookup(arr, calibration, region, dark, min_lit, lookup, near_light):
    """The reference look-up; ``(normals, albedo, residual, valid, n_lit)``.

    ``lookup`` holds the method, refinement and implementation of
    :meth:`SignatureTable.lookup`; ``near_light`` is ``(near, corrected, near_lights)``.
    """
    near, corrected, near_lights = near_light
    dtype = float_dtype(arr)
    m, h, w = arr.shape
    finite = np.all(np.isfinite(arr), axis=0)
    # a float64 threshold: numpy compares float32 frames with a Python float in float32
    n_lit = np.sum(np.where(np.isfinite(arr), arr, 0) > np.float64(dark), axis=0)
    n_lit = n_lit.astype(np.uint8) if m < 256 else n_lit
    valid = region & finite & (n_lit >= min_lit)
    normals = np.full((h, w, 3), np.nan, dtype=dtype)
    albedo = np.full((h, w), np.nan, dtype=dtype)
    residual = np.full((h, w), np.nan, dtype=dtype)
    # far-light look-up where no correction applies, the near-light one where it does
    fix = valid & corrected if near is not None else np.zeros_like(valid)
    far = valid & ~fix
    if far.any():
        n, a, r, _ = calibration.table.lookup(arr[:, far].T, **lookup)
        normals[far] = n
        albedo[far] = a
        residual[far] = r
    if fix.any():
        rows, cols = np.nonzero(fix)
        z = near["depth"]
        z = np.full(rows.shape, z[0, 0]) if z.shape == (1, 1) else z[fix]
        n, a, r = near_light_numpy(calibration.table, arr[:, fix].T, cols, rows, z, near_lights)
        normals[fix] = n
        albedo[fix] = a
        residual[fix] = r
    return normals, albedo, residual, valid, n_lit


def ebps_normals(
    frames,
    calibration: Calibration,
    *,
    mask=None,
    dark_threshold=None,
    min_lit: int = 3,
    method: str = "grid",
    refine: str = "affine",
    implementation: str = "numba",
    rig=None,
    light_ids=None,
    near_lights=None,
    depth=None,
    near_mask=None,
) -> EBPSResult:
    """Normals, albedo and match residual of every pixel by example-based look-up.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Linear intensities, dark frame subtracted, lights in the calibration's order.
    calibration : Calibration
    mask : ndarray of shape (H, W), optional
        Pixels to reconstruct (default: all).
    dark_threshold : float, optional
        A frame counts as lit at a pixel above this intensity; default
        :func:`default_dark_threshold` of the frames.
    min_lit : int
        Pixels with fewer lit frames (at least 3) get no normal and are marked.
    method : {"grid", "grid-exact", "brute"}
    refine : {"affine", "gauss-newton", "none"}
    implementation : {"numba", "numpy"}
        See :meth:`SignatureTable.lookup`.
    rig, light_ids : optional
        Where the frames come from; checked against the calibration.
    near_lights : NearLights, optional
        Correct each pixel's observation for the falloff and direction of near point
        lights at its 3-D point (see :class:`NearLights`); needs ``depth`` and
        ``refine="affine"``.
    depth : float or ndarray of shape (H, W), optional
        Distance of the surface along the optical axis in metres (a face's distance from
        its size, or an integrated depth map); finite and positive where the
        correction applies.
    near_mask : ndarray of shape (H, W) of bool, optional
        The pixels that get the near-light correction (e.g. the face and a margin);
        the others of ``mask`` get the far-light look-up. Default: all of ``mask``.

    Returns
    -------
    EBPSResult
    """
    arr = _checked_frames(frames, calibration, rig, light_ids, method, refine, implementation)
    if isinstance(min_lit, bool) or not isinstance(min_lit, int | np.integer) or min_lit < 3:
        raise ValueError(f"min_lit must be an integer >= 3; got {min_lit!r}")
    m, h, w = arr.shape
    dtype = float_dtype(arr)
    region = check_mask("mask", mask, (h, w))
    if dark_threshold is None:
        dark_threshold = default_dark_threshold(arr)
    dark_threshold = float(dark_threshold)
    near, corrected = _near_params(near_lights, depth, near_mask, refine, region, m)
    if method != "brute" and implementation == "numba" and refine != "gauss-newton":
        search = "exact" if method == "grid-exact" else "seeded"
        normals, albedo, residual, valid, n_lit = _compiled_lookup(
            arr, calibration, region, dark_threshold, min_lit, refine, search, near, dtype
        )
    else:
        lookup = dict(method=method, refine=refine, implementation=implementation)
        normals, albedo, residual, valid, n_lit = _numpy_lookup(
            arr,
            calibration,
            region,
            dark_threshold,
            min_lit,
            lookup,
            (near, corrected, near_lights),
        )
    marked = region & ~valid
    ran = "numpy" if method == "brute" else implementation
    return EBPSResult(
        normals=normals,
        albedo=albedo,
        residual=residual,
        valid=valid,
        marked=marked,
        n_lit=n_lit,
        dark_threshold=dark_threshold,
        method=method,
        refine=refine,
        implementation=ran,
    )
