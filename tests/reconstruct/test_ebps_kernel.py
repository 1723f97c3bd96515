"""The compiled EBPS kernels: compiled lazily, found in numba's disk cache, one per light count."""

import os
import subprocess
import sys

import numpy as np
import pytest

from reconstruct import SignatureTable, calibrate_sphere, evaluate_shading
from tests.reconstruct._spheres import angles_deg, render_sphere

# Run in this process and in a fresh one: a small table's compiled look-up, then what
# numba's dispatcher of the pixel kernel reports about its disk cache.
_LOOKUP = """
import numpy as np
from reconstruct import SignatureTable, evaluate_shading, fibonacci_hemisphere
from reconstruct._ebps_kernel import get_kernel

coef = np.load({coef!r})
table = SignatureTable.from_model(coef, {degree}, 2000)
s = evaluate_shading(coef, fibonacci_hemisphere(50), {degree})
table.lookup(s[(s > 0).all(axis=1)], method="grid-exact")
kernel = get_kernel(coef.shape[0])
dispatcher = getattr(kernel, "func", kernel)  # a functools.partial of it
print(sum(dispatcher.stats.cache_hits.values()), sum(dispatcher.stats.cache_misses.values()))
"""


@pytest.fixture(scope="module")
def calibration():
    frames, _, _ = render_sphere(size=120, radius=54.0, gloss=0.3)
    return calibrate_sphere(frames, degree=4, table_size=3000)


def test_a_new_process_loads_the_kernel_from_the_disk_cache(calibration, tmp_path):
    # The kernels were closures capturing other dispatchers: numba keys a closure's
    # cache entry by its pickled cells, a dispatcher pickles with a per-process id, so
    # every process missed, recompiled (~6 s) and wrote a new entry.
    coef_path = tmp_path / "coef.npy"
    np.save(coef_path, calibration.coefficients)
    code = _LOOKUP.format(coef=os.fspath(coef_path), degree=calibration.degree)
    exec(compile(code, "<lookup>", "exec"), {})  # compiles (and saves) or loads the entry
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    hits, misses = (int(v) for v in out.stdout.split())
    assert (hits, misses) == (1, 0)


def test_three_light_kernel_equals_the_numpy_reference(calibration):
    # A light count of its own (its own compiled specialisation): the certified search
    # and affine step against the brute-force numpy path, to rounding (float64 records).
    coef = calibration.coefficients[:3]
    table = SignatureTable.from_model(coef, calibration.degree, 3000)
    rng = np.random.default_rng(7)
    v = rng.normal(size=(4000, 3))
    v[:, 2] = np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    s = evaluate_shading(coef, v, calibration.degree)
    keep = (s > 1e-3 * s.max()).all(axis=1)
    s = s[keep] * rng.uniform(0.2, 1.0, size=(keep.sum(), 1))
    assert s.shape[0] > 1000
    n, a, r, _ = table.lookup(s, method="grid-exact", refine="affine")
    n_ref, a_ref, r_ref, _ = table.lookup(
        s, method="brute", refine="affine", implementation="numpy"
    )
    assert angles_deg(n, n_ref).max() < 1e-9
    np.testing.assert_allclose(a, a_ref, rtol=1e-12)
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-12)
