import numpy as np
import pytest

from ijpf_drake.core.paths import make_path, resample_polyline, text_polyline


@pytest.mark.parametrize("name", ["letter_I", "letter_C", "letter_R", "letter_A", "square",
                                  "heart_small", "heart_big", "star", "brush", "text:ICRA"])
def test_paths_start_at_origin_and_respect_spacing(name):
    waypoints = make_path(name, size=0.01, spacing=0.0015)
    assert waypoints.ndim == 2 and waypoints.shape[1] == 3 and len(waypoints) > 3
    np.testing.assert_allclose(waypoints[0], 0.0)
    steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    assert steps.max() <= 0.0015 + 1e-12
    np.testing.assert_allclose(waypoints[:, 2], 0.0)  # the xy plane


def test_letter_height_and_heart_sizes():
    letter = make_path("letter_I", size=0.012, spacing=0.001)
    assert np.ptp(letter[:, 1]) == pytest.approx(0.012)
    small = make_path("heart_small", spacing=0.0005)
    assert np.ptp(small[:, 0]) == pytest.approx(5.4e-3)
    assert np.ptp(small[:, 1]) == pytest.approx(5.2e-3)
    big = make_path("heart_big", spacing=0.0005)
    assert (np.ptp(big[:, 0]), np.ptp(big[:, 1])) == pytest.approx((12.1e-3, 12.4e-3))


def test_square_corners_are_kept_and_plane_and_offset_apply():
    square = make_path("square", size=0.01, spacing=0.003, plane="xz", offset=(0, 0.001, 0))
    for corner in ([0.01, 0.001, 0.0], [0.01, 0.001, 0.01], [0.0, 0.001, 0.01]):
        assert np.min(np.linalg.norm(square - corner, axis=1)) < 1e-12
    np.testing.assert_allclose(square[:, 1], 0.001)


@pytest.mark.parametrize("name", ["letter_I", "letter_C", "square", "heart_big", "star"])
def test_centre_anchor_centres_the_bounding_box_on_the_offset(name):
    start = make_path(name, size=0.006, spacing=0.001)
    centred = make_path(name, size=0.006, spacing=0.001, anchor="centre", offset=(0.001, 0, 0))
    # The same path, shifted: its bounding box is centred on the offset.
    np.testing.assert_allclose(np.diff(centred, axis=0), np.diff(start, axis=0), atol=1e-15)
    box_centre = 0.5 * (centred.min(axis=0) + centred.max(axis=0))
    np.testing.assert_allclose(box_centre, [0.001, 0.0, 0.0], atol=1e-15)
    assert np.max(np.abs(centred - [0.001, 0.0, 0.0]), axis=0)[:2] == pytest.approx(
        0.5 * np.ptp(start, axis=0)[:2])


def test_resample_keeps_endpoints():
    points = resample_polyline([[0, 0], [1, 0]], 0.3)
    np.testing.assert_allclose(points[[0, -1]], [[0, 0], [1, 0]])
    assert len(points) == 5


def test_words_advance_left_to_right():
    word = text_polyline("II")
    assert word[:, 0].max() > 1.0 and word[:, 1].max() == pytest.approx(1.0)


@pytest.mark.parametrize("call, message", [
    (lambda: make_path("spiral"), "unknown path"),
    (lambda: make_path("square", size=-1), "size"),
    (lambda: make_path("square", spacing=0), "spacing"),
    (lambda: make_path("square", plane="xw"), "plane"),
    (lambda: make_path("square", offset=(0, 0)), "offset"),
    (lambda: make_path("square", anchor="middle"), r"unknown anchor 'middle'.*'start', 'centre'"),
    (lambda: make_path("text:I?"), "glyph"),
    (lambda: make_path("text: "), "non-empty"),
])
def test_bad_paths_are_rejected(call, message):
    with pytest.raises(ValueError, match=message):
        call()
