"""Illumination cones of subjects seen under a few near-frontal lights (the Yale B protocol).

Each subject's cone comes from calibrated photometric stereo of its lit training images
and a Poisson-integrated height (:func:`subject_surface`), optionally blended with a
shape prior (:func:`shape_priors`: the gallery's median height and a PCA face model fitted
to the subject's height, placed on the Yale B crops by :func:`yaleb_model_basis`), then
:func:`build_cones` renders the cone. :func:`probe_translations` makes the translated
probes that :meth:`recognition.ConeMatcher.decision_function` searches.
"""

from __future__ import annotations

import numpy as np

import reconstruct
from recognition._cones import cone_template
from recognition._photometric import fit_albedo, height_normals, photometric_stereo
from recognition._shape_prior import fill_harmonic, fit_model_height, model_height_basis, scale_tilt

# The Surrey Face Model on the cropped Yale B (168 x 192 pixels): the model's origin (near the
# nose tip) at this (column, row) and this many pixels per millimetre, measured on the median
# photometric-stereo albedo of the 27 subjects (eye centres at rows 11, columns 8 and 33,
# mouth line at row 37 of the 42 x 48 grid) and confirmed by the fit residual of the median
# height, which is smallest there over a grid of +-10 % in scale and +-1.5 pixels in position.
_YALEB_MODEL_CENTER = (83.5, 95.5)
_YALEB_MODEL_SCALE = 1.536
_YALEB_SHAPE = (192, 168)


def yaleb_model_basis(model, shape):
    """A PCA face model rendered onto a (resized) cropped Yale B grid.

    Parameters
    ----------
    model : capture.PcaFaceModel
        The shape model (mean, orthonormal basis, eigenvalues, triangles; millimetres).
    shape : (H, W)
        The grid the 192 x 168 crops were resized to.

    Returns
    -------
    mean_height, basis_height
        As :func:`recognition.model_height_basis` (pixel units of the grid).
    """
    H, W = shape
    sy, sx = H / _YALEB_SHAPE[0], W / _YALEB_SHAPE[1]
    center = ((_YALEB_MODEL_CENTER[0] + 0.5) * sx - 0.5, (_YALEB_MODEL_CENTER[1] + 0.5) * sy - 0.5)
    return model_height_basis(
        model.mean,
        model.basis,
        model.eigenvalues,
        model.triangles,
        (H, W),
        scale=_YALEB_MODEL_SCALE * np.sqrt(sx * sy),
        center=center,
    )


def shape_priors(surfaces, *, model_basis=None, model_weight=0.0, reg=30.0):
    """Each subject's shape prior: the gallery's median height, blended with a model fit.

    With ``model_weight`` > 0 the prior of subject ``k`` is ``(1 - model_weight) * median +
    model_weight * fit_k``, where ``fit_k`` is the PCA face model (``model_basis``, as
    :func:`yaleb_model_basis` gives it) fitted to the subject's height with the plane left
    out (:func:`recognition.fit_model_height`), keeping the model's own tilt, and filled
    harmonically where the model does not reach. The median alone holds the population's
    shape including the bias photometric stereo shares across subjects; the fit holds the
    subject's own large-scale shape as a plausible face.

    Parameters
    ----------
    surfaces : list of dict
        :func:`subject_surface` results (only ``"height"`` is read).
    model_basis : (ndarray of shape (H, W), ndarray of shape (H, W, K)), optional
        The mean height and height basis of the face model; needed when ``model_weight`` > 0.
    model_weight : float
        Weight of the model fit in [0, 1].
    reg : float
        Ridge weight of the fit (see :func:`recognition.fit_model_height`).

    Returns
    -------
    list of ndarray of shape (H, W)
        One prior height per surface.
    """
    median = np.median([sf["height"] for sf in surfaces], axis=0)
    if model_weight <= 0:
        return [median] * len(surfaces)
    mean_height, basis_height = model_basis
    out = []
    for sf in surfaces:
        fit, _ = fit_model_height(sf["height"], mean_height, basis_height, reg=reg)
        out.append((1.0 - model_weight) * median + model_weight * fill_harmonic(fit))
    return out


def lit_frames(images):
    """Which frames saw their light: mean above 5% of the median frame mean.

    A few subset-1 frames of Yale B are black (the strobe did not fire; they are flagged
    ``.bad``); as photometric-stereo input they would claim a shadow everywhere.

    Parameters
    ----------
    images : ndarray of shape (n_images, H, W)

    Returns
    -------
    ndarray of shape (n_images,), bool
    """
    means = images.reshape(len(images), -1).mean(axis=1)
    return means > 0.05 * np.median(means)


def subject_surface(images, light_directions, *, name="the subject"):
    """Photometric stereo and Poisson integration of one subject's lit training frames.

    Parameters
    ----------
    images : ndarray of shape (n_images, H, W)
        The subject's training images (Yale B subset 1); black frames (:func:`lit_frames`)
        are left out.
    light_directions : ndarray of shape (n_images, 3)
        Unit light directions of the images.
    name : str
        The subject's name, for the error messages.

    Returns
    -------
    dict
        ``"height"`` (H, W): the integrated height with its median over the grid
        subtracted (so heights of several subjects can be combined); ``"albedo"`` (H, W)
        and ``"normals"`` (H, W, 3): the raw photometric-stereo estimates;
        ``"images"`` (n_lit, H, W) and ``"lights"`` (n_lit, 3): the lit frames.

    Raises
    ------
    ValueError
        With fewer than 3 lit frames, or valid normals on less than half the pixels.
    """
    lit = lit_frames(images)
    if lit.sum() < 3:
        raise ValueError(f"{name} has fewer than 3 lit subset-1 frames")
    images, lights = images[lit], light_directions[lit]
    albedo, normals = photometric_stereo(images, lights)
    ok = np.all(np.isfinite(normals), axis=-1) & (normals[..., 2] > 0.05)
    if ok.mean() < 0.5:
        raise ValueError(
            f"photometric stereo of {name} gave normals on only {ok.mean():.0%} of the pixels"
        )
    normals = np.where(ok[..., None], normals, np.array([0.0, 0.0, 1.0]))
    albedo = np.where(ok, albedo, 0.0)
    height = reconstruct.integrate(normals)
    return {
        "height": height - np.median(height),
        "albedo": albedo,
        "normals": normals,
        "images": images,
        "lights": lights,
    }


def build_cones(
    surf,
    *,
    rays,
    dims,
    height_scale,
    extra,
    shadows,
    surface="integrated",
    prior_height=None,
    prior_weight=0.0,
    column_tilt=1.0,
):
    """Cone template of one subject from its :func:`subject_surface`.

    With ``surface="integrated"`` the cone uses the normals of the integrated height (which
    are integrable, so the noise of seven near-frontal lights is smoothed away) and the
    albedo refitted to them; with ``"ps"`` the raw photometric-stereo normals and albedo.
    ``prior_weight`` > 0 (with ``"integrated"``) blends the height with ``prior_height``
    (the gallery's median face) first: ``(1 - w) * height + w * prior``. Lights within 12
    degrees of the camera axis fix the fine relief but hardly the large-scale shape (the
    depth of the nose against the forehead and cheeks, a tilt), which decides where the
    shadows of extreme lights fall; faces share that shape far more than their
    photometric-stereo estimates do. ``column_tilt`` (with ``"integrated"``) scales the
    left-right slope of that height's plane (:func:`recognition.scale_tilt`; 0 levels it,
    1 keeps it): under lights within 12 degrees of the camera axis the slope is mostly the
    error of the light calibration (missing one of the two 10-degree side lights shifts it
    by about 0.2 pixel per pixel), while a frontal face is left-right symmetric.
    """
    height, albedo, normals = surf["height"], surf["albedo"], surf["normals"]
    if surface == "integrated":
        if prior_weight > 0:
            height = (1.0 - prior_weight) * height + prior_weight * prior_height
        if column_tilt != 1.0:
            height = scale_tilt(height, column=column_tilt)
        normals = height_normals(height)
        albedo = fit_albedo(surf["images"], surf["lights"], normals)
        albedo = np.where(np.isfinite(albedo), albedo, 0.0)
    gens = surf["images"] if extra == "train" else None
    return cone_template(
        albedo,
        normals,
        height,
        n_rays=rays,
        dims=dims,
        shadows=shadows,
        height_scale=height_scale,
        extra=gens,
    )


def probe_translations(full, size, step):
    """The test probes (subsets 2-5) translated by ``step`` source pixels, then resized.

    Parameters
    ----------
    full : capture.YaleBSet
        The set at its source resolution.
    size : (H, W)
        The grid of the evaluation.
    step : int
        Translation in source pixels; the eight translations of the 3 x 3 grid
        ``{-step, 0, step}^2`` without the identity are made.

    Returns
    -------
    ndarray of shape (8, n_probes, H, W)
        For :meth:`recognition.ConeMatcher.distances`.
    """
    test = full.select(full.subset > 1)
    steps = (-step, 0, step)
    return np.stack(
        [test.resized(size, shift=(dy, dx)).images for dy in steps for dx in steps if dy or dx]
    )
