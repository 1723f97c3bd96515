"""Shading functions of the lights: a monomial basis, its weighted least-squares fit, renders.

Each light's shading function ``L_i(n)`` (the intensity of a point of unit albedo with
unit normal ``n``) is modelled as a linear combination of the monomials
``x**r * y**s * z**t`` with ``r + s + t`` in ``{d, d - 1}`` (Saracchini et al. 2013,
§5.6, eqs. 10-13). On the unit sphere these span the spherical harmonics up to degree
``d``: ``(d + 1)**2`` functions, 49 for the default ``d = 6``.

Axis convention: x to the image's right, y up, z toward the camera.
"""

from __future__ import annotations

import numpy as np

from _checks import check_array


def monomial_exponents(degree: int) -> np.ndarray:
    """Exponents of the monomial basis of ``degree``.

    Parameters
    ----------
    degree : int
        Basis degree ``d`` (at least 1).

    Returns
    -------
    exponents : ndarray of shape (n_basis, 3)
        Rows ``(r, s, t)`` with ``r + s + t`` in ``{d, d - 1}``; ``n_basis = (d + 1)**2``.
    """
    degree = _check_degree(degree)
    rows = []
    for total in (degree, degree - 1):
        for r in range(total, -1, -1):
            for s in range(total - r, -1, -1):
                rows.append((r, s, total - r - s))
    return np.array(rows, dtype=np.int64)


def _check_degree(degree) -> int:
    if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 1:
        raise ValueError(f"degree must be an integer >= 1; got {degree!r}")
    return int(degree)


def _powers(normals: np.ndarray, max_power: int) -> np.ndarray:
    """Powers 0..max_power of each coordinate: shape (max_power + 1, P, 3)."""
    p = np.empty((max_power + 1,) + normals.shape, dtype=normals.dtype)
    p[0] = 1.0
    for k in range(1, max_power + 1):
        p[k] = p[k - 1] * normals
    return p


def monomial_basis(normals, degree: int, *, derivatives: bool = False):
    """Evaluate the monomial basis (and optionally its gradient) at ``normals``.

    Parameters
    ----------
    normals : ndarray of shape (P, 3)
        Unit normals (x right, y up, z toward the camera).
    degree : int
        Basis degree ``d``.
    derivatives : bool
        Also return the partial derivatives with respect to x, y and z.

    Returns
    -------
    basis : ndarray of shape (P, n_basis)
    gradient : ndarray of shape (P, n_basis, 3)
        Only when ``derivatives`` is true.
    """
    n = check_array("normals", normals, ndim=2)
    if n.shape[1] != 3:
        raise ValueError(f"normals must have shape (P, 3); got {n.shape}")
    n = n.astype(np.float64, copy=False)
    exps = monomial_exponents(degree)
    pw = _powers(n, int(degree))  # (d+1, P, 3)
    px, py, pz = pw[exps[:, 0], :, 0], pw[exps[:, 1], :, 1], pw[exps[:, 2], :, 2]  # (B, P)
    basis = np.ascontiguousarray((px * py * pz).T)
    if not derivatives:
        return basis
    grad = np.zeros(basis.shape + (3,), dtype=np.float64)
    for axis, (pa, others) in enumerate(((px, py * pz), (py, px * pz), (pz, px * py))):
        e = exps[:, axis]
        lower = pw[np.maximum(e - 1, 0), :, axis]  # (B, P)
        grad[:, :, axis] = (e[:, None] * lower * others).T
        del pa
    return basis, grad


def fit_shading(
    normals,
    intensities,
    *,
    degree: int = 6,
    weights=None,
    albedo=1.0,
    robust: bool = True,
    n_iter: int = 5,
    ridge: float = 1e-6,
    shadow=None,
):
    """Fit each light's shading function by weighted least squares on the monomial basis.

    Minimises, for each light ``i``, ``sum_p w_pi (I_pi - albedo_p * b(n_p) . c_i)**2 +
    ridge * ||c_i||**2`` (the ridge is relative to the mean diagonal of the normal
    matrix, and only keeps the fit defined where the samples leave directions of the
    basis unconstrained). With ``robust`` the weights are re-estimated
    ``n_iter`` times with Tukey's biweight on the residuals (scale from their median
    absolute deviation), so that isolated bad samples (dust, inter-reflections, noise in
    highlights) lose their influence.

    Parameters
    ----------
    normals : ndarray of shape (P, 3)
        Unit normals of the samples.
    intensities : ndarray of shape (n_lights, P)
        Observed intensities of the samples under each light.
    degree : int
        Basis degree ``d``.
    weights : ndarray of shape (n_lights, P) or (P,), optional
        Non-negative sample weights (0 excludes a sample, e.g. a saturated one).
    albedo : float or ndarray of shape (P,)
        Known albedo of the samples.
    robust : bool
        Iteratively reweight with Tukey's biweight.
    n_iter : int
        Number of reweighting iterations when ``robust``.
    ridge : float
        Relative Tikhonov regularisation.
    shadow : float, optional
        Samples at or below this intensity are attached or cast shadow. They are
        *censored*: the model only has to be at or below them (its negative values are
        clipped when evaluated), so the polynomial does not ring to fit the kink at the
        terminator. ``None`` treats every sample as a plain observation.

    Returns
    -------
    coefficients : ndarray of shape (n_lights, n_basis)
    residuals : ndarray of shape (n_lights,)
        Weighted RMS residual of each light's fit, in intensity units.
    """
    n = check_array("normals", normals, ndim=2, finite=True).astype(np.float64)
    if n.shape[1] != 3:
        raise ValueError(f"normals must have shape (P, 3); got {n.shape}")
    obs = check_array("intensities", intensities, ndim=2, finite=True).astype(np.float64)
    if obs.shape[1] != n.shape[0]:
        raise ValueError(
            f"intensities must have shape (n_lights, {n.shape[0]}) to match normals; got {obs.shape}"
        )
    n_lights, n_samples = obs.shape
    if weights is None:
        w0 = np.ones_like(obs)
    else:
        w0 = np.asarray(weights, dtype=np.float64)
        if w0.shape == (n_samples,):
            w0 = np.broadcast_to(w0, obs.shape)
        if w0.shape != obs.shape:
            raise ValueError(
                f"weights must have shape {obs.shape} or ({n_samples},); got {w0.shape}"
            )
        if np.any(~np.isfinite(w0)) or np.any(w0 < 0):
            raise ValueError("weights must be finite and non-negative")
    rho = np.broadcast_to(np.asarray(albedo, dtype=np.float64), (n_samples,))
    basis = monomial_basis(n, degree) * rho[:, None]  # (P, B)
    n_basis = basis.shape[1]
    if n_samples < n_basis:
        raise ValueError(
            f"normals must hold at least n_basis = {n_basis} samples for degree {degree}; "
            f"got {n_samples}"
        )
    # Hundreds of small products: one BLAS thread is several times faster than a
    # contended pool on a loaded machine (and never slower here); the limit is undone on
    # return.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_all(obs, w0, basis, shadow, robust, n_iter, ridge, degree)


def _fit_all(obs, w0, basis, shadow, robust, n_iter, ridge, degree):
    n_lights, n_samples = obs.shape
    n_basis = basis.shape[1]
    coefs = np.zeros((n_lights, n_basis))
    resid = np.zeros(n_lights)
    for i in range(n_lights):
        w = w0[i].copy()
        if np.count_nonzero(w) < n_basis:
            raise ValueError(
                f"light {i} has {np.count_nonzero(w)} usable samples; the degree-{degree} fit "
                f"needs at least {n_basis}"
            )
        c = _weighted_lstsq(basis, obs[i], w, ridge)
        in_shadow = np.zeros(n_samples, dtype=bool) if shadow is None else obs[i] <= shadow
        iterations = max(n_iter if robust else 0, 5 if in_shadow.any() else 0)
        for _ in range(iterations):
            pred = basis @ c
            r = obs[i] - pred
            # a shadow sample the model already predicts as dark is satisfied
            satisfied = in_shadow & (pred <= obs[i])
            r = np.where(satisfied, 0.0, r)
            used = (w0[i] > 0) & ~satisfied
            w = w0[i] * ~satisfied
            if robust:
                scale = 1.4826 * np.median(np.abs(r[used])) if used.any() else 0.0
                scale = max(scale, 1e-6 * max(np.max(np.abs(obs[i])), 1e-12))
                u = r / (4.685 * scale)
                w = w * np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
            if np.count_nonzero(w) < n_basis:
                break
            c_new = _weighted_lstsq(basis, obs[i], w, ridge)
            done = np.max(np.abs(c_new - c)) <= 1e-7 * max(np.max(np.abs(c)), 1e-300)
            c = c_new
            if done:
                break
        coefs[i] = c
        r = obs[i] - basis @ c
        if shadow is not None:
            r = np.where(in_shadow, np.maximum(-r, 0.0), r)
        resid[i] = np.sqrt(np.sum(w0[i] * r**2) / max(np.sum(w0[i]), 1e-300))
    return coefs, resid


def _weighted_lstsq(basis, y, w, ridge):
    used = w > 0
    b = basis[used]
    a = b * w[used, None]
    ata = b.T @ a
    lam = ridge * np.trace(ata) / ata.shape[0]
    ata[np.diag_indices_from(ata)] += lam
    return np.linalg.solve(ata, a.T @ y[used])


def evaluate_shading(coefficients, normals, degree: int, *, clip: bool = True) -> np.ndarray:
    """Evaluate the fitted shading functions at ``normals``.

    Parameters
    ----------
    coefficients : ndarray of shape (n_lights, n_basis)
    normals : ndarray of shape (P, 3)
    degree : int
    clip : bool
        Clip negative values (the polynomial's undershoot in shadow) to 0.

    Returns
    -------
    shading : ndarray of shape (P, n_lights)
    """
    coefs = _check_coefficients(coefficients, degree)
    values = monomial_basis(normals, degree) @ coefs.T
    return np.maximum(values, 0.0) if clip else values


def _check_coefficients(coefficients, degree):
    coefs = check_array("coefficients", coefficients, ndim=2, finite=True).astype(np.float64)
    n_basis = (_check_degree(degree) + 1) ** 2
    if coefs.shape[1] != n_basis:
        raise ValueError(
            f"coefficients must have shape (n_lights, {n_basis}) for degree {degree}; "
            f"got {coefs.shape}"
        )
    return coefs


def render_virtual_sphere(coefficients, degree: int, normals, *, albedo=1.0) -> np.ndarray:
    """Render "virtual reference" images of a sphere from the fitted shading functions.

    Parameters
    ----------
    coefficients : ndarray of shape (n_lights, n_basis)
    degree : int
    normals : ndarray of shape (H, W, 3)
        Normal map of the sphere (NaN outside it), e.g. from :func:`sphere_normals`.
    albedo : float

    Returns
    -------
    images : ndarray of shape (n_lights, H, W)
        ``albedo * L_i(n)``, 0 where the normal is NaN; compare with the real frames (§5.7).
    """
    nm = check_array("normals", normals, ndim=3)
    if nm.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {nm.shape}")
    coefs = _check_coefficients(coefficients, degree)
    valid = np.all(np.isfinite(nm), axis=2)
    out = np.zeros((coefs.shape[0],) + nm.shape[:2])
    out[:, valid] = (albedo * evaluate_shading(coefs, nm[valid], degree)).T
    return out
