"""Fixtures shared by the reconstruct tests."""

import pytest

from reconstruct import NearLights, calibrate_sphere
from tests.reconstruct._nearlight_scene import FOCAL, LIGHTS, PP, RADIUS, render_sphere


@pytest.fixture(scope="module", params=[0.0, 0.3], ids=["lambert", "glossy"])
def scene(request):
    """Calibrated on a sphere at 2 m; the test sphere closer and off the axis."""
    gloss = request.param
    frames, _, _, _ = render_sphere((0.0, 0.0, -2.0), gloss)
    cal = calibrate_sphere(frames, focal=FOCAL, principal_point=PP, table_size=10000)
    near = NearLights.from_calibration(
        cal, LIGHTS, sphere_radius_m=RADIUS, focal=FOCAL, principal_point=PP
    )
    test = render_sphere((0.05, -0.03, -1.75), gloss)
    return cal, near, test
