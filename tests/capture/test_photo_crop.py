"""Face boxes of an ordinary photo under a lamp the booth never used."""

import numpy as np
import pytest

from capture import SyntheticBooth, photo_crops
from capture._synth_photo import render_photo


def test_the_first_box_holds_the_face():
    booth = SyntheticBooth(seed=7)
    image, truth = render_photo(booth, 0, 1, np.array([0.3, 0.2, 0.93]), seed=1)
    crops = photo_crops(image)
    rows, cols = np.nonzero(truth.face_mask)
    x, y, w, h = crops[0].raw_box
    assert x <= cols.mean() <= x + w and y <= rows.mean() <= y + h
    assert crops[0].attempts[crops[0].method] == "found"
    centres = [(c.raw_box[0] + c.raw_box[2] / 2, c.raw_box[1] + c.raw_box[3] / 2) for c in crops]
    for i in range(len(centres)):  # boxes of one face found twice are dropped
        for j in range(i):
            assert np.hypot(*np.subtract(centres[i], centres[j])) >= 12.0


def test_no_face_is_an_error_naming_every_try():
    with pytest.raises(ValueError, match="no face found in the image .*haar: .*bright: "):
        photo_crops(np.zeros((120, 160)))
