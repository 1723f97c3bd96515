"""Illumination cones (Georghiades, Belhumeur and Kriegman, PAMI 2001).

The images of a convex Lambertian surface with ``B = albedo * normal`` under all distant
lights form a convex cone: every image is a non-negative combination of the extreme rays
``x_s = max(B s, 0)`` (with cast shadows, of the rendered images) for light directions ``s``
over the sphere. A template holds a sample of the extreme rays (for the exact cone distance
by non-negative least squares) and a low-dimensional linear subspace fitted to them by an
uncentred PCA (for the fast orthogonal-projection distance). A probe image is recognised by
its nearest cone or subspace. Real faces are not Lambertian: a robust cone distance (a Huber
loss minimised by reweighted NNLS, :func:`robust_cone_distance`) lets the few pixels the cone
cannot explain (specular highlights, misplaced shadow edges, background) count linearly;
optionally the residuals are weighted by a shot-noise model and saturated pixels left out,
so that the bright lit part of an extreme-light image does not drown the dim rest.

Axes: x to the image's right, y up, z toward the camera; row index grows downward. Heights
are in pixel units. Probe and template must be on the same grid (align the probe first).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import nnls

from _checks import check_array, check_mask, check_option, float_dtype
from recognition._shadows import _albedo_normals, cast_shadows


def sphere_directions(n, *, hemisphere=False) -> np.ndarray:
    """Nearly uniform unit directions on the sphere (a Fibonacci spiral).

    Parameters
    ----------
    n : int
        Number of directions (at least 1).
    hemisphere : bool
        Only the half toward the camera (z > 0).

    Returns
    -------
    ndarray of shape (n, 3)
        Unit vectors, x right, y up, z toward the camera; deterministic.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be a positive integer; got {n}")
    i = np.arange(n) + 0.5
    z = 1.0 - i / n if hemisphere else 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def random_light_directions(n, *, seed=0, max_angle=90.0) -> np.ndarray:
    """Random light directions, uniform over a cap around the camera axis.

    Parameters
    ----------
    n : int
    seed : int
        Seed of the generator (deterministic).
    max_angle : float
        Largest angle to the camera axis in degrees (90 gives the front hemisphere).

    Returns
    -------
    ndarray of shape (n, 3)
    """
    if not (0 < max_angle <= 180):
        raise ValueError(f"max_angle must be in (0, 180] degrees; got {max_angle!r}")
    rng = np.random.default_rng(seed)
    zmin = np.cos(np.deg2rad(max_angle))
    z = rng.uniform(zmin, 1.0, size=int(n))
    phi = rng.uniform(0.0, 2 * np.pi, size=int(n))
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def extreme_rays(
    albedo,
    normals,
    height=None,
    mask=None,
    *,
    n_rays=80,
    directions=None,
    shadows="cast",
    height_scale=1.0,
    shadow_method="numpy",
):
    """Extreme-ray images ``max(B s, 0)`` of a surface, with cast shadows optional.

    Parameters
    ----------
    albedo : ndarray of shape (H, W)
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the camera); NaN where there is none.
    height : ndarray of shape (H, W), optional
        Height in pixel units; required for ``shadows="cast"``.
    mask : ndarray of shape (H, W), bool, optional
        Pixels of the face (default: finite normals and albedo).
    n_rays : int
        Number of light directions sampled uniformly over the whole sphere (ignored when
        ``directions`` is given).
    directions : ndarray of shape (n_rays, 3), optional
        Light directions to use instead.
    shadows : {"cast", "attached"}
    height_scale : float
        Height factor for the shadow test (< 1 flattens the surface).
    shadow_method : {"numpy", "numba"}

    Returns
    -------
    rays : ndarray of shape (n_rays, H, W)
        Images; NaN outside the mask.
    directions : ndarray of shape (n_rays, 3)
    """
    check_option("shadows", shadows, ("cast", "attached"))
    b, m = _albedo_normals(albedo, normals, mask)
    if directions is None:
        directions = sphere_directions(n_rays)
    directions = check_array("directions", directions, ndim=2, finite=True, dtype=float)
    if directions.shape[1] != 3:
        raise ValueError(f"directions must have shape (n_rays, 3); got {directions.shape}")
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    if shadows == "cast":
        if height is None:
            raise ValueError('height is required for shadows="cast"')
        h = check_array("height", height, ndim=2)
        if h.shape != m.shape:
            raise ValueError(f"height must have shape {m.shape}; got {h.shape}")
    out = np.empty((len(directions),) + m.shape, dtype=float_dtype(albedo, normals))
    for k, s in enumerate(directions):
        shade = np.maximum(b @ s, 0.0)
        if shadows == "cast":
            shadow = cast_shadows(h, s, m, height_scale=height_scale, method=shadow_method)
            shade[shadow] = 0.0
        out[k] = np.where(m, shade, np.nan)
    return out, directions


@dataclass(frozen=True)
class ConeTemplate:
    """One subject's illumination cone on a fixed image grid.

    Attributes
    ----------
    rays : ndarray of shape (n_generators, P), float32
        The extreme rays (and any extra generators such as an ambient image) over the P
        pixels of ``mask``, in row-major order.
    basis : ndarray of shape (P, k), float32
        Orthonormal basis of the k-D subspace fitted to the rays by uncentred PCA.
    mask : ndarray of shape (H, W), bool
        Pixels the template covers.
    """

    rays: np.ndarray
    basis: np.ndarray
    mask: np.ndarray

    def __post_init__(self):
        rays = np.asarray(self.rays)
        basis = np.asarray(self.basis)
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.dtype != bool:
            raise ValueError(f"mask must be a 2-D boolean array; got {mask.dtype} {mask.shape}")
        p = int(mask.sum())
        if rays.ndim != 2 or rays.shape[1] != p:
            raise ValueError(f"rays must have shape (n_generators, {p}); got {rays.shape}")
        if basis.ndim != 2 or basis.shape[0] != p or basis.shape[1] > rays.shape[0]:
            raise ValueError(
                f"basis must have shape ({p}, k) with k <= {rays.shape[0]}; got {basis.shape}"
            )
        if not (np.all(np.isfinite(rays)) and np.all(np.isfinite(basis))):
            raise ValueError("rays and basis must be finite")

    @property
    def shape(self):
        """The image grid (H, W)."""
        return self.mask.shape

    @property
    def dims(self):
        """Dimension k of the subspace."""
        return self.basis.shape[1]


def _fit_basis(rays, dims):
    u, sv, _ = np.linalg.svd(rays.T.astype(np.float64), full_matrices=False)
    rank = int(np.sum(sv > sv[0] * 1e-10)) if sv.size and sv[0] > 0 else 0
    if rank == 0:
        raise ValueError("the rays are all zero: no cone to build (check albedo and mask)")
    k = rank if dims is None else min(int(dims), rank)
    return u[:, :k]


def cone_template_from_rays(rays, mask=None, *, dims=11, extra=None) -> ConeTemplate:
    """Build a template from ray images (and extra non-negative generators).

    Parameters
    ----------
    rays : ndarray of shape (n_rays, H, W)
        Images in the cone (e.g. from :func:`extreme_rays`); NaN outside the face.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to keep (default: where every ray is finite).
    dims : int or None
        Dimension of the PCA subspace (9-11 usual); None keeps the span of all generators.
    extra : ndarray of shape (m, H, W), optional
        More generators, e.g. the subject's ambient image or real training images.

    Returns
    -------
    ConeTemplate
    """
    rays = check_array("rays", rays, ndim=3)
    if extra is not None:
        extra = check_array("extra", extra, ndim=(2, 3))
        extra = extra[None] if extra.ndim == 2 else extra
        if extra.shape[1:] != rays.shape[1:]:
            raise ValueError(
                f"extra must have shape (m, {rays.shape[1]}, {rays.shape[2]}); got {extra.shape}"
            )
        rays = np.concatenate([rays, extra.astype(rays.dtype)], axis=0)
    finite = np.all(np.isfinite(rays), axis=0)
    m = check_mask("mask", mask, rays.shape[1:]) & finite
    if not m.any():
        raise ValueError("mask leaves no pixel where every ray is finite")
    if dims is not None and int(dims) < 1:
        raise ValueError(f"dims must be a positive integer or None; got {dims!r}")
    r = rays[:, m].astype(np.float64)
    basis = _fit_basis(r, dims)
    return ConeTemplate(rays=r.astype(np.float32), basis=basis.astype(np.float32), mask=m)


def cone_template(
    albedo,
    normals,
    height=None,
    mask=None,
    *,
    n_rays=80,
    dims=11,
    shadows="cast",
    height_scale=1.0,
    extra=None,
    shadow_method="numpy",
) -> ConeTemplate:
    """Build a cone template from a reconstruction (booth or photometric stereo).

    Parameters
    ----------
    albedo : ndarray of shape (H, W)
    normals : ndarray of shape (H, W, 3)
        Unit normals, x right, y up, z toward the camera; NaN outside the face.
    height : ndarray of shape (H, W), optional
        Height in pixel units (``height_mm / mm_per_pixel`` for the booth); required for
        ``shadows="cast"``.
    mask : ndarray of shape (H, W), bool, optional
        Face pixels (default: finite normals and albedo).
    n_rays : int
        Extreme rays sampled uniformly over the sphere (60-80 or more).
    dims : int or None
        PCA subspace dimension (9-11); None for the span of all rays.
    shadows : {"cast", "attached"}
    height_scale : float
        Height factor for the shadow test.
    extra : ndarray of shape (m, H, W), optional
        Extra generators (ambient image, real images).
    shadow_method : {"numpy", "numba"}

    Returns
    -------
    ConeTemplate
    """
    rays, _ = extreme_rays(
        albedo,
        normals,
        height,
        mask,
        n_rays=n_rays,
        shadows=shadows,
        height_scale=height_scale,
        shadow_method=shadow_method,
    )
    return cone_template_from_rays(rays, mask, dims=dims, extra=extra)


def _probe_vectors(images, mask):
    x = np.asarray(images)
    if x.ndim == 2 and x.shape == mask.shape:
        x = x[None]
    if x.ndim != 3 or x.shape[1:] != mask.shape:
        raise ValueError(
            f"images must have shape (n, {mask.shape[0]}, {mask.shape[1]}) or "
            f"({mask.shape[0]}, {mask.shape[1]}); got {x.shape}"
        )
    v = x[:, mask].astype(np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError("images must be finite on the template's mask")
    return v


def _unit(v):
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


def subspace_distance(template: ConeTemplate, images) -> np.ndarray:
    """Relative distance of images to the template's subspace by orthogonal projection.

    Parameters
    ----------
    template : ConeTemplate
    images : ndarray of shape (n, H, W) or (H, W)

    Returns
    -------
    ndarray of shape (n,)
        ``||x - U U^T x|| / ||x||`` in [0, 1] (0 for an all-zero image).
    """
    v = _unit(_probe_vectors(images, template.mask))
    u = template.basis.astype(np.float64)
    resid = v - (v @ u) @ u.T
    return np.linalg.norm(resid, axis=1)


class _ConeSolver:
    """Exact NNLS distance to a cone, reduced through a QR factorisation of the rays."""

    def __init__(self, rays):
        q, r = np.linalg.qr(rays.T.astype(np.float64))
        self.q, self.r = q, r

    def distance(self, v):
        out = np.empty(len(v))
        c = v @ self.q
        perp2 = np.maximum(np.sum(v * v, axis=1) - np.sum(c * c, axis=1), 0.0)
        for i in range(len(v)):
            _, rnorm = nnls(self.r, c[i], maxiter=50 * self.r.shape[1])
            out[i] = np.sqrt(perp2[i] + rnorm * rnorm)
        return out


def cone_distance(template: ConeTemplate, images) -> np.ndarray:
    """Relative distance of images to the template's cone by non-negative least squares.

    ``min_{a >= 0} ||R^T a - x|| / ||x||`` over the generators ``R`` (scipy.optimize.nnls on
    the QR-reduced problem, which has the same minimiser and residual).

    Parameters
    ----------
    template : ConeTemplate
    images : ndarray of shape (n, H, W) or (H, W)

    Returns
    -------
    ndarray of shape (n,)
        In [0, 1]; never below :func:`subspace_distance` to the span of all rays.
    """
    v = _unit(_probe_vectors(images, template.mask))
    return _ConeSolver(template.rays).distance(v)


def _gram_nnls(rays, w, x):
    """``min_{a >= 0} ||sqrt(w) (R^T a - x)||`` through the Gram matrix ``R W R^T``.

    With ``R W R^T = L L^T`` the objective is ``||L^T a - L^-1 R W x||^2`` plus a constant,
    so NNLS runs on an (n, n) problem instead of a (P, n) one (same minimiser). A relative
    jitter of 1e-10 on the diagonal keeps the factorisation defined for repeated or zero
    generators. With fewer than 8 pixels per generator the (P, n) problem is solved
    directly (it is then as cheap and not squared in condition).
    """
    n, p = rays.shape
    if p < 8 * n:  # few pixels per generator: the direct problem is as small and better posed
        sw = np.sqrt(w)
        coef, _ = nnls((rays * sw).T, x * sw, maxiter=50 * n)
        return coef
    rw = rays * w
    g = rw @ rays.T
    g[np.diag_indices(n)] += 1e-10 * max(float(np.trace(g)) / n, 1e-300)
    low = np.linalg.cholesky(g)
    y = np.linalg.solve(low, rw @ x)
    coef, _ = nnls(low.T, y, maxiter=50 * n)
    return coef


def _huber_fit(rays, x, threshold, scale, n_iter):
    """Huber-loss non-negative fit ``min_{a >= 0} sum rho_c(x - R^T a)`` by IRLS.

    Starts from the least-squares NNLS fit, fixes the threshold ``c`` (``threshold`` times
    the robust spread of its residuals, or times the probe's RMS value) and reweights by
    ``min(1, c / |r|)``; each reweighted NNLS lowers the Huber loss (majorise-minimise).
    Returns the coefficients and ``sqrt(2 sum rho_c(r))`` at the last fit.

    ``rays`` has shape (n_generators, P) and ``x`` shape (P,).
    """
    coef = _gram_nnls(rays, np.ones_like(x), x)
    r = x - coef @ rays
    rms = np.sqrt(np.mean(x * x))
    if scale == "mad":
        c = threshold * max(1.4826 * float(np.median(np.abs(r))), 1e-6 * rms)
    else:
        c = threshold * rms
    if c <= 0:  # an all-zero probe: the fit is exact
        return coef, 0.0
    for _ in range(n_iter):
        w = np.minimum(1.0, c / np.maximum(np.abs(r), 1e-300))
        coef = _gram_nnls(rays, w, x)
        r = x - coef @ rays
    ar = np.abs(r)
    rho = np.where(ar <= c, 0.5 * ar * ar, c * ar - 0.5 * c * c)
    return coef, float(np.sqrt(2.0 * np.sum(rho)))


def _check_robust(threshold, n_iter, scale="mad", noise_floor=None, saturation=None):
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive number; got {threshold!r}")
    if int(n_iter) != n_iter or n_iter < 0:
        raise ValueError(f"n_iter must be a non-negative integer; got {n_iter!r}")
    check_option("scale", scale, ("mad", "rms"))
    for name, value in (("noise_floor", noise_floor), ("saturation", saturation)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number or None; got {value!r}")
    return float(threshold), int(n_iter)


def _noise_whitened(rays, x, noise_floor, saturation):
    """The fit problem with saturated pixels dropped and rows weighted by shot noise.

    A camera pixel's noise variance grows with its signal (photon noise) above a floor
    (read noise, quantisation): ``var ~ noise_floor + value`` in grey levels. Weighting the
    squared residuals by ``1 / (noise_floor + (x + fit) / 2)``, with ``fit`` the
    least-squares cone fit, keeps the bright lit part of an extreme-light image (where a
    misplaced shadow edge or a highlight costs most) from drowning the dimly lit rest of
    the face, which carries the identity under such light. The mean of ``x`` and ``fit``
    is used because either alone over-weights the pixels one of them calls dark (a
    shadow the cone misplaces). Pixels at or above ``saturation`` say nothing about the
    light's strength and are dropped.

    ``rays`` has shape (n_generators, P) and ``x`` shape (P,), in grey levels. Returns the
    scaled generators and probe of the whitened problem, or None for an all-dark probe.
    """
    if saturation is not None:
        keep = x < saturation
        rays, x = rays[:, keep], x[keep]
    norm = float(np.linalg.norm(x))
    if norm == 0:
        return None
    x = x / norm
    if noise_floor is None:
        return rays, x
    fit = _gram_nnls(rays, np.ones_like(x), x) @ rays
    w = 1.0 / (noise_floor / norm + 0.5 * (x + np.maximum(fit, 0.0)))
    sw = np.sqrt(w / np.mean(w))
    return rays * sw, x * sw


def _robust_distance(rays, x, threshold, scale, n_iter, noise_floor, saturation):
    """Relative Huber distance of one probe ``x`` (grey levels, shape (P,)) to a cone."""
    if noise_floor is None and saturation is None:
        return _huber_fit(rays, _unit(x), threshold, scale, n_iter)[1]
    problem = _noise_whitened(rays, x, noise_floor, saturation)
    if problem is None:  # an all-dark probe lies in every cone
        return 0.0
    r, xw = problem
    return _huber_fit(r, xw, threshold, scale, n_iter)[1] / float(np.linalg.norm(xw))


def robust_cone_distance(
    template: ConeTemplate,
    images,
    *,
    threshold=0.5,
    scale="mad",
    n_iter=3,
    noise_floor=None,
    saturation=None,
):
    """Distance of images to the template's cone under a Huber loss (robust to highlights).

    Each probe is scaled to unit norm and fitted by ``min_{a >= 0} sum_p rho_c(x_p -
    (R^T a)_p)`` with the Huber function ``rho_c(r) = r^2 / 2`` for ``|r| <= c`` and
    ``c |r| - c^2 / 2`` beyond, solved by iteratively reweighted NNLS from the
    least-squares fit. The threshold ``c`` is fixed after that fit: ``threshold`` times the
    robust spread of its residuals (``scale="mad"``, 1.4826 times the median absolute
    residual) or times the probe's root-mean-square value (``scale="rms"``). With ``"mad"``
    a template that explains most pixels and misses a few (specular highlights, misplaced
    shadow edges, background) pays linearly for the few, while one that misses everywhere
    keeps a nearly quadratic loss.

    Parameters
    ----------
    template : ConeTemplate
    images : ndarray of shape (n, H, W) or (H, W)
    threshold : float
        Huber threshold in units of ``scale`` (large values give :func:`cone_distance`).
    scale : {"mad", "rms"}
    n_iter : int
        Reweighting iterations after the least-squares fit (0 gives the Huber loss of the
        least-squares fit).
    noise_floor : float, optional
        Sensor noise variance floor in the images' grey levels. When given, each pixel's
        residual is weighted by ``1 / (noise_floor + (x + fit) / 2)`` (shot noise, with
        ``fit`` the least-squares cone fit; weights scaled to mean 1) before the Huber fit,
        and the distance is relative to the weighted norm of the probe.
    saturation : float, optional
        Grey level at or above which a probe pixel is saturated and left out.

    Returns
    -------
    ndarray of shape (n,)
        ``sqrt(2 sum rho_c(r))`` in [0, 1]; without ``noise_floor`` and ``saturation``
        never above :func:`cone_distance` (the Huber loss of the least-squares fit is below
        half its squared residual and every reweighted NNLS step lowers it). An all-zero
        probe has distance 0.
    """
    threshold, n_iter = _check_robust(threshold, n_iter, scale, noise_floor, saturation)
    v = _probe_vectors(images, template.mask)
    rays = template.rays.astype(np.float64)
    return np.array(
        [_robust_distance(rays, x, threshold, scale, n_iter, noise_floor, saturation) for x in v]
    )


def render_lamp_photos(
    albedo,
    normals,
    height=None,
    mask=None,
    *,
    n=1,
    seed=0,
    max_angle=60.0,
    intensity=1.0,
    ambient=0.05,
    noise=0.01,
    shadows="cast",
    height_scale=1.0,
):
    """Grey photos of a reconstructed face under random lamps (the booth never used them).

    Each photo is the Lambertian image under one random distant light within ``max_angle``
    of the camera axis, with cast shadows, a uniform ambient term, Gaussian noise and
    clipping to [0, 1]. Meant for testing cone templates with synthetic walkers.

    Parameters
    ----------
    albedo : ndarray of shape (H, W)
    normals : ndarray of shape (H, W, 3)
        x right, y up, z toward the camera; NaN outside the face.
    height : ndarray of shape (H, W), optional
        Height in pixel units (needed for ``shadows="cast"``).
    mask : ndarray of shape (H, W), bool, optional
    n : int
        Number of photos.
    seed : int
        Seed of the lamps and the noise (deterministic).
    max_angle : float
        Largest lamp angle to the camera axis, degrees.
    intensity, ambient, noise : float
        Lamp strength, ambient term (times the albedo), noise standard deviation.
    shadows : {"cast", "attached"}
    height_scale : float

    Returns
    -------
    photos : ndarray of shape (n, H, W)
        Zero outside the mask (the background of the photo).
    lights : ndarray of shape (n, 3)
    """
    from recognition._shadows import render_point_light

    lights = random_light_directions(n, seed=seed, max_angle=max_angle)
    rng = np.random.default_rng([int(seed), 1])
    photos = []
    for s in lights:
        img = render_point_light(
            albedo,
            normals,
            s,
            height,
            mask,
            shadows=shadows,
            height_scale=height_scale,
            intensity=intensity,
            ambient=ambient,
        )
        img = np.nan_to_num(img, nan=0.0) + rng.normal(0.0, noise, size=img.shape)
        photos.append(np.clip(img, 0.0, 1.0))
    return np.stack(photos), lights


def cone_projection(
    template: ConeTemplate,
    image,
    *,
    loss="l2",
    threshold=0.5,
    scale="mad",
    n_iter=3,
    noise_floor=None,
    saturation=None,
):
    """The nearest image in the template's cone and its non-negative coefficients.

    Parameters
    ----------
    template : ConeTemplate
    image : ndarray of shape (H, W)
    loss : {"l2", "huber"}
        Least-squares fit (:func:`cone_distance`) or the robust fit of
        :func:`robust_cone_distance`.
    threshold, scale, n_iter, noise_floor, saturation
        Huber threshold, its unit, the reweighting iterations, the shot-noise weighting
        and the saturation level (see :func:`robust_cone_distance`).

    Returns
    -------
    fit : ndarray of shape (H, W)
        ``R^T a`` on the template's mask (same scale as ``image``), NaN outside it.
    coefficients : ndarray of shape (n_generators,)
        The non-negative ``a``.
    distance : float
        The relative distance, as :func:`cone_distance` (or :func:`robust_cone_distance`)
        gives it.
    """
    check_option("loss", loss, ("l2", "huber"))
    v = _probe_vectors(image, template.mask)[0]
    if v.ndim != 1 or np.asarray(image).ndim != 2:
        raise ValueError(f"image must have shape {template.mask.shape}; got {np.shape(image)}")
    rays = template.rays.astype(np.float64)
    norm = np.linalg.norm(v)
    if loss == "huber":
        threshold, n_iter = _check_robust(threshold, n_iter, scale, noise_floor, saturation)
        if noise_floor is None and saturation is None:
            x = v / norm if norm > 0 else v
            coef, dist = _huber_fit(rays, x, threshold, scale, n_iter)
            coef = coef * norm
        else:
            problem = _noise_whitened(rays, v, noise_floor, saturation)
            if problem is None:
                coef, dist = np.zeros(len(rays)), 0.0
            else:
                r, xw = problem
                coef, dist = _huber_fit(r, xw, threshold, scale, n_iter)
                kept = v if saturation is None else v[v < saturation]
                # back to grey levels: the whitened problem divides the probe by its norm
                coef = coef * float(np.linalg.norm(kept))
                dist = dist / float(np.linalg.norm(xw))
    else:
        coef, rnorm = nnls(rays.T, v, maxiter=50 * len(rays))
        dist = float(rnorm / norm) if norm > 0 else 0.0
    fit = np.full(template.mask.shape, np.nan)
    fit[template.mask] = coef @ rays
    return fit, coef, dist


_ROBUST_PARAMS = ("threshold", "scale", "n_iter", "noise_floor", "saturation")


class ConeMatcher:
    """Nearest illumination cone (or cone subspace) classifier.

    Parameters
    ----------
    method : {"cone", "subspace"}
        Exact cone distance by NNLS, or distance to the PCA subspace of each template.
    loss : {"l2", "huber"}
        Least-squares cone distance (:func:`cone_distance`) or the robust Huber distance
        (:func:`robust_cone_distance`); ``"huber"`` needs ``method="cone"``.
    threshold : float
        Huber threshold in units of ``scale``.
    scale : {"mad", "rms"}
        Unit of the threshold: the robust spread of the least-squares residuals or the
        probe's RMS value (see :func:`robust_cone_distance`).
    n_iter : int
        Huber reweighting iterations.
    noise_floor : float, optional
        With ``loss="huber"``, weight the residuals by shot noise above this variance
        floor (grey levels; see :func:`robust_cone_distance`).
    saturation : float, optional
        With ``loss="huber"``, leave out probe pixels at or above this grey level.
    shortlist : int, optional
        With ``loss="huber"``, compute the robust distance only to the ``shortlist``
        templates nearest by the least-squares distance; the others keep their
        least-squares distance, which bounds their robust distance from above. None (the
        default) computes it for every template.
    max_shift : int
        Translate each probe by up to this many whole pixels along rows and columns and keep
        its smallest distance to a template (default 0: no search, unless ``distances`` is
        given the translations). Data sets that come pre-aligned are aligned only to a pixel
        or so: the cropped Yale B images of one subject lie up to 9 pixels apart at 168 x
        192 (2.4 at 42 x 48), measured by phase correlation of their high-passed
        near-frontal images. Under side light a shadow edge moved by a pixel costs a cone
        more than the difference between two faces. Whole pixels, because interpolating a
        fractional shift blurs the probe; finer steps come from translating the images at
        their source resolution before resizing (the ``translations`` of ``distances``).
        The probe's border is extended by its edge values.
    shift_shortlist : int
        Search the translations only for the ``shift_shortlist`` templates nearest to the
        untranslated probe (default 3); the others keep their untranslated distance. Each
        translation costs one distance per template searched.

    Attributes
    ----------
    templates_ : list of ConeTemplate
    classes_ : ndarray of shape (n_templates,)
        Label of each template.
    """

    def __init__(
        self,
        method="subspace",
        *,
        loss="l2",
        threshold=0.5,
        scale="mad",
        n_iter=3,
        noise_floor=None,
        saturation=None,
        shortlist=None,
        max_shift=0,
        shift_shortlist=3,
    ):
        self.method = method
        self.loss = loss
        self.threshold = threshold
        self.scale = scale
        self.n_iter = n_iter
        self.noise_floor = noise_floor
        self.saturation = saturation
        self.shortlist = shortlist
        self.max_shift = max_shift
        self.shift_shortlist = shift_shortlist

    def fit(self, templates, labels=None):
        """Store the templates (all on one grid) and their labels (default 0..n-1)."""
        check_option("method", self.method, ("cone", "subspace"))
        check_option("loss", self.loss, ("l2", "huber"))
        if self.loss == "huber":
            if self.method != "cone":
                raise ValueError('loss="huber" needs method="cone"; got method="subspace"')
            _check_robust(
                self.threshold, self.n_iter, self.scale, self.noise_floor, self.saturation
            )
            if self.shortlist is not None and (
                int(self.shortlist) != self.shortlist or self.shortlist < 1
            ):
                raise ValueError(
                    f"shortlist must be a positive integer or None; got {self.shortlist!r}"
                )
        elif self.noise_floor is not None or self.saturation is not None:
            raise ValueError(
                'noise_floor and saturation weight the robust distance: they need loss="huber"'
            )
        for name, low in (("max_shift", 0), ("shift_shortlist", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
        templates = list(templates)
        if not templates or not all(isinstance(t, ConeTemplate) for t in templates):
            raise ValueError("templates must be a non-empty sequence of ConeTemplate")
        shape = templates[0].shape
        for t in templates:
            if t.shape != shape:
                raise ValueError(f"templates must share one grid {shape}; got {t.shape}")
        if labels is None:
            labels = np.arange(len(templates))
        labels = np.asarray(labels)
        if labels.shape != (len(templates),):
            raise ValueError(f"labels must have shape ({len(templates)},); got {labels.shape}")
        self.templates_ = templates
        self.classes_ = labels
        exact = self.method == "cone" and not (self.loss == "huber" and self.shortlist is None)
        self._solvers = [_ConeSolver(t.rays) for t in templates] if exact else None
        return self

    def distances(self, images, translations=None) -> np.ndarray:
        """Relative distances of shape (n_images, n_templates).

        Parameters
        ----------
        images : ndarray of shape (n_images, H, W) or (H, W)
        translations : ndarray of shape (n_translations, n_images, H, W), optional
            The same probes translated by the caller (e.g. by whole pixels at the source
            resolution, then resized to the grid: sub-pixel steps without interpolation
            blur). Each probe's distance to its ``shift_shortlist`` nearest templates is the
            smallest over the probe and its translations; given, they replace the whole-pixel
            search of ``max_shift``.
        """
        if not hasattr(self, "templates_"):
            raise ValueError("this ConeMatcher is not fitted yet; call fit first")
        imgs = np.asarray(images)
        imgs = imgs[None] if imgs.ndim == 2 else imgs
        d = self._untranslated(imgs)
        if translations is not None:
            moved = np.asarray(translations)
            if moved.ndim != 4 or moved.shape[1:] != imgs.shape:
                raise ValueError(
                    f"translations must have shape (n_translations,) + {imgs.shape}; "
                    f"got {moved.shape}"
                )
            return self._shift_search(d, list(moved))
        if self.max_shift > 0:
            m = int(self.max_shift)
            # order 0: whole pixels are copied exactly, the border repeated
            moved = [
                ndimage.shift(imgs, (0, dy, dx), order=0, mode="nearest")
                for dy in range(-m, m + 1)
                for dx in range(-m, m + 1)
                if dy or dx
            ]
            return self._shift_search(d, moved)
        return d

    def _untranslated(self, imgs):
        if self.loss == "huber" and self.shortlist is None:
            return np.stack([self._robust_to(t, imgs) for t in self.templates_], axis=1)
        d = np.stack(
            [self._least_squares_to(k, t, imgs) for k, t in enumerate(self.templates_)], axis=1
        )
        if self.loss == "huber":
            for j, t, rows in self._shortlisted(d, self.shortlist):
                d[rows, j] = self._robust_to(t, imgs[rows])
        return d

    def _shortlisted(self, d, k):
        """``(j, template, rows)``: the probes (rows of ``d``) with template j among their k
        nearest, for each template that has any."""
        near = np.argsort(d, axis=1, kind="stable")[:, : int(k)]
        for j, t in enumerate(self.templates_):
            rows = np.flatnonzero(np.any(near == j, axis=1))
            if rows.size:
                yield j, t, rows

    def _shift_search(self, d, moved):
        """``d`` lowered to the smallest distance over the probes' translations ``moved``."""
        out = d.copy()
        for j, t, rows in self._shortlisted(d, self.shift_shortlist):
            for images in moved:
                out[rows, j] = np.minimum(out[rows, j], self._distance_to(j, t, images[rows]))
        return out

    def _distance_to(self, j, template, images):
        """The distances of ``images`` to template ``j`` as ranked finally (robust if huber)."""
        if self.loss == "huber":
            return self._robust_to(template, images)
        return self._least_squares_to(j, template, images)

    def _least_squares_to(self, j, template, images):
        if self.method == "cone":
            return self._solvers[j].distance(_unit(_probe_vectors(images, template.mask)))
        return subspace_distance(template, images)

    def _robust_to(self, template, images):
        # the robust fit's parameters are the matcher's own, under the same names
        params = {name: getattr(self, name) for name in _ROBUST_PARAMS}
        return robust_cone_distance(template, images, **params)

    def decision_function(self, images, translations=None) -> np.ndarray:
        """Scores of shape (n_images, n_templates): minus the distances (higher is closer)."""
        return -self.distances(images, translations)

    def predict(self, images, translations=None) -> np.ndarray:
        """Label of the nearest template for each image, shape (n_images,)."""
        d = self.distances(images, translations)
        return self.classes_[np.argmin(d, axis=1)]
