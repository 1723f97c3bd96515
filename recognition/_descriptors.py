"""Descriptors of aligned normal maps: PCA (and LDA) learned from a training gallery.

Each feature group (the normal map's components, and optionally the log-albedo) gets
its own projection, so that matchers can weight the groups separately:

1. the pixels of the canonical grid that most training faces cover form the support;
2. per group, a PCA is fitted on the support (missing pixels imputed by iterating
   projection and reconstruction, i.e. EM-PCA), coefficients whitened by the model
   variances;
3. optionally (``lda=True``) a Fisher discriminant on the whitened coefficients, scaled
   so that the within-person covariance of the training set is the identity.

A face with pixels missing from the support is projected by the maximum-a-posteriori
estimate of its coefficients from the pixels it has (the PCA prior fills nothing in:
missing pixels simply carry no evidence). The descriptor carries a fixed ``version``
string; a stored state of another version is refused.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from _checks import check_option
from recognition._estimator import Estimator, check_fitted

DESCRIPTOR_VERSION = "facebooth.normal-map-pca-lda/1"


def _stack(faces, use_albedo):
    """(normals (N, G*G*3), albedo (N, G*G) or None, valid (N, G*G), grid shape)."""
    faces = list(faces)
    if not faces:
        raise ValueError("faces must hold at least one aligned face; got none")
    shape = None
    normals, albedo, valid = [], [], []
    for i, f in enumerate(faces):
        for attr in ("normals", "mask") + (("albedo",) if use_albedo else ()):
            if not hasattr(f, attr):
                raise ValueError(
                    f"faces[{i}] must be an AlignedFace (with normals, albedo, mask); "
                    f"it has no {attr!r}"
                )
        n = np.asarray(f.normals, dtype=np.float64)
        if n.ndim != 3 or n.shape[2] != 3:
            raise ValueError(f"faces[{i}].normals must have shape (G, G, 3); got {n.shape}")
        if shape is None:
            shape = n.shape[:2]
        elif n.shape[:2] != shape:
            raise ValueError(
                f"faces[{i}].normals must have the grid shape of faces[0] {shape}; got {n.shape[:2]}"
            )
        m = np.asarray(f.mask, dtype=bool) & np.all(np.isfinite(n), axis=2)
        if use_albedo:
            a = np.asarray(f.albedo, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"faces[{i}].albedo must have shape {shape}; got {a.shape}")
            m &= np.isfinite(a) & (a > 0)
            la = np.log(np.where(m, a, 1.0))
            if m.any():
                la = la - np.median(la[m])  # invariant to the overall gain
            albedo.append(np.where(m, la, 0.0).ravel())
        normals.append(np.where(m[..., None], n, 0.0).reshape(-1))
        valid.append(m.ravel())
    return (
        np.stack(normals),
        np.stack(albedo) if use_albedo else None,
        np.stack(valid),
        shape,
    )


def _derotate(nrm, valid, mean_field, sup):
    """Rotate every face's normals (N, P*3) onto ``mean_field`` (S, 3) over support ``sup``.

    Kabsch: with ``H = sum_i n_i mu_i^T`` over the face's valid support pixels, the best
    rotation is ``R = V diag(1, 1, det) U^T`` from ``H = U S V^T``. Returns rotated
    copies (invalid entries keep 0).
    """
    N = nrm.shape[0]
    n3 = nrm.reshape(N, -1, 3)
    out = n3.copy()
    for i in range(N):
        v = valid[i, sup]
        if v.sum() < 3:
            continue
        a = n3[i, sup][v]
        H = a.T @ mean_field[v]
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
        Rm = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        out[i] = np.where(valid[i][:, None], n3[i] @ Rm.T, 0.0)
    return out.reshape(N, -1)


def _mean_field(nrm, valid, sup):
    n3 = nrm.reshape(nrm.shape[0], -1, 3)[:, sup]
    w = valid[:, sup, None]
    mu = (n3 * w).sum(0) / np.maximum(w.sum(0), 1)
    return mu / np.maximum(np.linalg.norm(mu, axis=1, keepdims=True), 1e-12)


class _GroupPCA:
    """PCA with missing entries for one feature group (internal)."""

    def fit(self, X, V, n_components, n_iter=3):
        # X: (N, D) with garbage where V is False; V: (N, D) observed entries
        N, D = X.shape
        Xf = np.where(V, X, 0.0)
        cnt = np.maximum(V.sum(0), 1)
        mean = Xf.sum(0) / cnt
        Xf = np.where(V, X, mean)
        for _ in range(n_iter + 1):
            mean = Xf.mean(0)
            U, S, Vt = np.linalg.svd(Xf - mean, full_matrices=False)
            k = _n_keep(S, N, n_components)
            recon = mean + (U[:, :k] * S[:k]) @ Vt[:k]
            if V.all():
                break
            Xf = np.where(V, X, recon)
        var = S**2 / max(N - 1, 1)
        k = max(1, min(k, int(np.sum(var > 1e-9 * var[0]))))  # drop numerically empty ones
        self.mean = mean
        self.components = Vt[:k]  # (k, D)
        self.variances = var[:k]
        rest = var[k:]
        # noise variance per feature of the discarded directions; floored at 1e-3 of the
        # mean variance per feature so that the MAP projection stays well conditioned
        self.noise = max(float(rest.sum()) / max(D - k, 1), 1e-3 * float(var.sum()) / D)
        return self

    def project(self, X, V):
        """Whitened MAP coefficients (N, k) from observed entries."""
        C = self.components
        lam = self.variances
        Xc = np.where(V, X - self.mean, 0.0)
        rhs = Xc @ C.T  # (N, k) = V_o^T (x_o - mu_o)
        # Solve for the whitened coefficients w = c / sqrt(lam) directly:
        # (L^1/2 (I - C_m C_m^T) L^1/2 + noise I) w = L^1/2 rhs, well conditioned.
        sl = np.sqrt(lam)
        out = np.empty((X.shape[0], C.shape[0]))
        full = V.all(axis=1)
        if full.any():
            out[full] = rhs[full] * (sl / (lam + self.noise))
        eye = np.eye(C.shape[0])
        for i in np.flatnonzero(~full):
            Cm = C[:, ~V[i]] * sl[:, None]
            A = lam[:, None] * eye - Cm @ Cm.T + self.noise * eye
            out[i] = scipy.linalg.solve(A, sl * rhs[i], assume_a="pos")
        return out


def _n_keep(S, N, n_components):
    var = S**2
    if isinstance(n_components, float) and 0 < n_components < 1:
        frac = np.cumsum(var) / var.sum()
        k = int(np.searchsorted(frac, n_components) + 1)
    else:
        k = int(n_components)
    return max(1, min(k, S.size, N - 1 if N > 1 else 1))


class NormalMapDescriptor(Estimator):
    """Descriptor vectors of aligned faces: per-group PCA, optionally followed by LDA.

    Parameters
    ----------
    n_components : int or float
        PCA dimensions per group (an int), or the share of variance to keep (a float in
        (0, 1)). With ``lda=True`` it is also capped at ``n_samples - n_people`` so the
        within-person scatter stays invertible (the Fisherfaces rule).
    lda : bool
        Follow the PCA by a Fisher discriminant (learned on the training people).
    use_albedo : bool
        Add a second feature group from the log-albedo (normalised by its median).
    normal_components : {"xyz", "xy"}
        Which components of the unit normals enter the normals group.
    coverage : float
        A grid cell belongs to the support when at least this share of the training
        faces have a value there.
    min_valid : float
        A face must have values on at least this share of the support, otherwise
        ``transform`` refuses it.
    lda_shrinkage : float
        Shrinkage of the within-person scatter towards the identity in the LDA.
    derotate : bool
        Rotate each face's normals onto the training mean normal map (the rotation that
        best maps one onto the other, Wahba's problem solved by SVD) before the
        projection. This removes what a small error of the alignment's axes does to the
        normals (biased reconstructions tilt the facing axis by a few degrees).

    Attributes
    ----------
    support_ : ndarray of shape (G, G), bool
    feature_groups_ : ndarray of shape (n_features,), str
        ``"normals"`` or ``"albedo"`` for every output column (for
        :class:`WithinScatterMatcher`).
    n_features_out_ : int
    version : str
        Fixed version string of the descriptor's definition.
    """

    version = DESCRIPTOR_VERSION

    def __init__(
        self,
        n_components=0.99,
        lda=True,
        use_albedo=True,
        normal_components="xyz",
        coverage=0.9,
        min_valid=0.5,
        lda_shrinkage=1e-3,
        derotate=False,
    ):
        self.n_components = n_components
        self.lda = lda
        self.use_albedo = use_albedo
        self.normal_components = normal_components
        self.coverage = coverage
        self.min_valid = min_valid
        self.lda_shrinkage = lda_shrinkage
        self.derotate = derotate

    # ------------------------------------------------------------------ features
    def _features(self, faces):
        """Per group: (X (N, D), V (N, D)) on the support."""
        comps = check_option("normal_components", self.normal_components, ("xyz", "xy"))
        nrm, alb, valid, shape = _stack(faces, self.use_albedo)
        if hasattr(self, "support_") and shape != self.support_.shape:
            raise ValueError(
                f"faces must be aligned on the descriptor's grid {self.support_.shape}; got {shape}"
            )
        return nrm, alb, valid, shape, 3 if comps == "xyz" else 2

    def _group_arrays(self, nrm, alb, valid, support, nc):
        sup = support.ravel()
        n = nrm.reshape(nrm.shape[0], -1, 3)[:, sup, :nc]
        Vn = np.repeat(valid[:, sup, None], nc, axis=2)
        groups = {"normals": (n.reshape(n.shape[0], -1), Vn.reshape(n.shape[0], -1))}
        if alb is not None:
            groups["albedo"] = (alb[:, sup], valid[:, sup])
        return groups

    def fit(self, faces, y):
        """Learn the support, the PCA per group and (``lda=True``) the discriminant.

        Parameters
        ----------
        faces : sequence of AlignedFace
            Aligned training faces (a population disjoint from the test subjects).
        y : array_like of shape (n_faces,)
            Person labels.
        """
        nrm, alb, valid, shape, nc = self._features(faces)
        y = np.asarray(y)
        if y.shape != (valid.shape[0],):
            raise ValueError(
                f"y must have shape ({valid.shape[0]},) (one label per face); got {y.shape}"
            )
        classes, yi, counts = np.unique(y, return_inverse=True, return_counts=True)
        if classes.size < 2:
            raise ValueError(f"y must name at least two people; got {classes.size}")
        if self.lda and np.all(counts < 2):
            raise ValueError("lda=True needs people with at least two faces each in y")
        support = (valid.mean(axis=0) >= float(self.coverage)).reshape(shape)
        if support.sum() < 10:
            raise ValueError(
                f"fewer than 10 grid cells are covered by {self.coverage:.0%} of the training "
                f"faces ({int(support.sum())}); are the faces aligned?"
            )
        self.support_ = support
        self.classes_ = classes
        if self.derotate:
            sup = support.ravel()
            mu = _mean_field(nrm, valid, sup)
            for _ in range(2):  # the mean of the derotated faces, then once more
                mu = _mean_field(_derotate(nrm, valid, mu, sup), valid, sup)
            self.mean_normals_ = mu
            nrm = _derotate(nrm, valid, mu, sup)
        N = valid.shape[0]
        ncomp = self.n_components
        if not (isinstance(ncomp, float) and 0 < ncomp < 1) and not (
            isinstance(ncomp, int | np.integer) and ncomp >= 1
        ):
            raise ValueError(
                f"n_components must be an int >= 1 or a float in (0, 1); got {ncomp!r}"
            )
        self.pca_ = {}
        self.lda_ = {}
        outs, labels = [], []
        for name, (X, V) in self._group_arrays(nrm, alb, valid, support, nc).items():
            pca = _GroupPCA().fit(X, V, ncomp)
            if self.lda and pca.components.shape[0] > N - classes.size:
                k = max(1, N - classes.size)
                pca.components, pca.variances = pca.components[:k], pca.variances[:k]
            self.pca_[name] = pca
            Z = pca.project(X, V)
            if self.lda:
                W = _fit_lda(Z, yi, classes.size, float(self.lda_shrinkage))
                self.lda_[name] = W
                Z = Z @ W
            outs.append(Z)
            labels += [name] * Z.shape[1]
        self.feature_groups_ = np.array(labels)
        self.n_features_out_ = int(self.feature_groups_.size)
        self.train_coverage_ = float(valid[:, support.ravel()].mean())
        return self

    def transform(self, faces):
        """Descriptor vectors of aligned faces.

        Parameters
        ----------
        faces : sequence of AlignedFace

        Returns
        -------
        ndarray of shape (n_faces, n_features_out_), float32
            Columns grouped as in ``feature_groups_``.
        """
        check_fitted(self, "pca_")
        nrm, alb, valid, shape, nc = self._features(faces)
        cover = self._coverage(valid)
        bad = np.flatnonzero(cover < float(self.min_valid))
        if bad.size:
            raise ValueError(
                f"faces[{int(bad[0])}] has values on {cover[bad[0]]:.0%} of the descriptor's "
                f"support; at least {float(self.min_valid):.0%} is needed (is the face aligned?)"
            )
        if self.derotate:
            nrm = _derotate(nrm, valid, self.mean_normals_, self.support_.ravel())
        outs = []
        for name, (X, V) in self._group_arrays(nrm, alb, valid, self.support_, nc).items():
            Z = self.pca_[name].project(X, V)
            if self.lda:
                Z = Z @ self.lda_[name]
            outs.append(Z)
        return np.concatenate(outs, axis=1).astype(np.float32)

    def support_coverage(self, faces):
        """Fraction of the descriptor's support on which each face has values.

        :meth:`transform` refuses faces below ``min_valid``; a caller that must not fail
        on one face (a batch evaluation, an enrolment) checks them first.

        Parameters
        ----------
        faces : sequence of AlignedFace

        Returns
        -------
        ndarray of shape (n_faces,)
        """
        check_fitted(self, "pca_")
        return self._coverage(self._features(faces)[2])

    def _coverage(self, valid):
        return valid[:, self.support_.ravel()].mean(axis=1)

    def fit_transform(self, faces, y):
        faces = list(faces)
        return self.fit(faces, y).transform(faces)

    # --------------------------------------------------------------- persistence
    def get_state(self) -> dict:
        """The fitted descriptor as ``{"version", "meta", "arrays"}``.

        ``meta`` is JSON-able (parameters, groups, grid shape); ``arrays`` maps names to
        ndarrays. :meth:`from_state` rebuilds an identical descriptor.
        """
        check_fitted(self, "pca_")
        arrays = {"support": self.support_, "classes": self.classes_.astype(str)}
        if self.derotate:
            arrays["mean_normals"] = self.mean_normals_
        for name, pca in self.pca_.items():
            arrays[f"{name}.mean"] = pca.mean
            arrays[f"{name}.components"] = pca.components
            arrays[f"{name}.variances"] = pca.variances
            arrays[f"{name}.noise"] = np.array(pca.noise)
            if self.lda:
                arrays[f"{name}.lda"] = self.lda_[name]
        meta = {
            "params": {k: v for k, v in self.get_params().items()},
            "groups": list(self.pca_),
            "grid_shape": list(self.support_.shape),
            "n_features_out": self.n_features_out_,
            "train_coverage": self.train_coverage_,
        }
        return {"version": self.version, "meta": meta, "arrays": arrays}

    @classmethod
    def from_state(cls, state: dict):
        """Rebuild a fitted descriptor; refuses a state written by another version."""
        got = state.get("version")
        if got != cls.version:
            raise ValueError(
                f"descriptor state has version {got!r}; this code reads {cls.version!r} "
                "(re-enrol or retrain the descriptor)"
            )
        meta, arrays = state["meta"], state["arrays"]
        obj = cls(**meta["params"])
        obj.support_ = np.asarray(arrays["support"], dtype=bool)
        obj.classes_ = np.asarray(arrays["classes"])
        if obj.derotate:
            obj.mean_normals_ = np.asarray(arrays["mean_normals"], dtype=np.float64)
        obj.pca_, obj.lda_ = {}, {}
        labels = []
        for name in meta["groups"]:
            pca = _GroupPCA()
            pca.mean = np.asarray(arrays[f"{name}.mean"], dtype=np.float64)
            pca.components = np.asarray(arrays[f"{name}.components"], dtype=np.float64)
            pca.variances = np.asarray(arrays[f"{name}.variances"], dtype=np.float64)
            pca.noise = float(np.asarray(arrays[f"{name}.noise"]))
            obj.pca_[name] = pca
            width = pca.components.shape[0]
            if obj.lda:
                obj.lda_[name] = np.asarray(arrays[f"{name}.lda"], dtype=np.float64)
                width = obj.lda_[name].shape[1]
            labels += [name] * width
        obj.feature_groups_ = np.array(labels)
        obj.n_features_out_ = int(meta["n_features_out"])
        obj.train_coverage_ = float(meta["train_coverage"])
        return obj


def _fit_lda(Z, yi, n_classes, shrinkage):
    """Fisher discriminant directions (k, n_classes - 1) with W^T S_w W = I."""
    N, k = Z.shape
    mu = Z.mean(0)
    cnt = np.bincount(yi, minlength=n_classes).astype(float)
    cent = np.zeros((n_classes, k))
    np.add.at(cent, yi, Z)
    cent /= cnt[:, None]
    R = Z - cent[yi]
    dof = max(N - n_classes, 1)
    Sw = R.T @ R / dof
    Sw = (1 - shrinkage) * Sw + shrinkage * (np.trace(Sw) / k) * np.eye(k)
    D = (cent - mu) * np.sqrt(cnt)[:, None]
    Sb = D.T @ D / N
    vals, vecs = scipy.linalg.eigh(Sb, Sw)
    m = min(n_classes - 1, k)
    return vecs[:, ::-1][:, :m]
