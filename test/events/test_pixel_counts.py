"""pixel_event_counts: one tally per pixel, weighted or not; events off the image are not counted or wrapped."""

from __future__ import annotations

import numpy as np

from e2depth_ros.events.pixel_counts import pixel_event_counts


def test_counts_weights_and_off_image_events() -> None:
    # (3, 0) would wrap to (0, 1) in a flat index; (-1, 1) to (2, 0); (0, 2) is below the image
    x = np.array([0, 0, 2, 3, -1, 0, 1])
    y = np.array([0, 0, 1, 0, 1, 2, 1])
    counts = pixel_event_counts(x, y, 3, 2)
    np.testing.assert_array_equal(counts, [[2, 0, 0], [0, 1, 1]])
    signed = pixel_event_counts(x, y, 3, 2, weights=np.array([1, -1, -1, 1, 1, 1, 1]))
    np.testing.assert_array_equal(signed, [[0, 0, 0], [0, 1, -1]])
