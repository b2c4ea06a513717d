"""Writing paths for the POM: letters, words, hearts, a star, a brushing pattern.

Recommended import::

    from ijpf_drake.core.paths import make_path, PATH_NAMES
    waypoints = make_path("letter_I", size=0.01, spacing=0.002)   # (k, 3), metres

A path is a sequence of 3-D waypoint *offsets* in the camera frame, in metres,
starting at the origin: the controller adds them to the POM position at the
moment control starts, so every path begins where the grasp settled. Shapes
are drawn in a plane of the camera frame (``"xy"``, the image plane, by
default) and resampled so that consecutive waypoints are at most ``spacing``
apart, keeping every corner.

Names (:data:`PATH_NAMES`):

- ``letter_I``, ``letter_C``, ``letter_R``, ``letter_A``: the paper's letters
  (Fig. 4), ``size`` is the letter height;
- ``text:WORD``: any word in the built-in single-stroke font (A-Z, 0-9, space;
  the pen cannot lift, so strokes are joined by straight travel moves that are
  part of the path), ``size`` is the letter height;
- ``square``: a square of side ``size``;
- ``heart_small`` (5.4 x 5.2 mm) and ``heart_big`` (12.1 x 12.4 mm), the
  paper's Fig. 5a/b, whose sizes are fixed (``size`` is ignored);
- ``star``: a five-pointed star of outer diameter ``size``;
- ``brush``: a brushing pattern, back-and-forth strokes of length ``size``.
"""

from __future__ import annotations

import numpy as np

# Single-stroke glyphs on a grid 4 wide and 6 tall (y up); each glyph is a
# list of strokes, each stroke a list of grid points.
_GLYPHS: dict[str, list[list[tuple[float, float]]]] = {
    "A": [[(0, 0), (2, 6), (4, 0)], [(1, 3), (3, 3)]],
    "B": [[(0, 0), (0, 6), (3, 6), (4, 5), (3, 3), (0, 3)], [(3, 3), (4, 2), (4, 1), (3, 0), (0, 0)]],
    "C": [[(4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1)]],
    "D": [[(0, 0), (0, 6), (2, 6), (4, 4), (4, 2), (2, 0), (0, 0)]],
    "E": [[(4, 6), (0, 6), (0, 0), (4, 0)], [(0, 3), (3, 3)]],
    "F": [[(4, 6), (0, 6), (0, 0)], [(0, 3), (3, 3)]],
    "G": [[(4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1), (4, 3), (2, 3)]],
    "H": [[(0, 6), (0, 0)], [(0, 3), (4, 3)], [(4, 6), (4, 0)]],
    "I": [[(1, 6), (3, 6)], [(2, 6), (2, 0)], [(1, 0), (3, 0)]],
    "J": [[(4, 6), (4, 1), (3, 0), (1, 0), (0, 1)]],
    "K": [[(0, 6), (0, 0)], [(4, 6), (0, 2)], [(1, 3), (4, 0)]],
    "L": [[(0, 6), (0, 0), (4, 0)]],
    "M": [[(0, 0), (0, 6), (2, 3), (4, 6), (4, 0)]],
    "N": [[(0, 0), (0, 6), (4, 0), (4, 6)]],
    "O": [[(1, 0), (0, 1), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1), (3, 0), (1, 0)]],
    "P": [[(0, 0), (0, 6), (3, 6), (4, 5), (4, 4), (3, 3), (0, 3)]],
    "Q": [[(1, 0), (0, 1), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1), (3, 0), (1, 0)],
          [(2, 2), (4, 0)]],
    "R": [[(0, 0), (0, 6), (3, 6), (4, 5), (4, 4), (3, 3), (0, 3)], [(1, 3), (4, 0)]],
    "S": [[(4, 5), (3, 6), (1, 6), (0, 5), (0, 4), (1, 3), (3, 3), (4, 2), (4, 1), (3, 0),
           (1, 0), (0, 1)]],
    "T": [[(0, 6), (4, 6)], [(2, 6), (2, 0)]],
    "U": [[(0, 6), (0, 1), (1, 0), (3, 0), (4, 1), (4, 6)]],
    "V": [[(0, 6), (2, 0), (4, 6)]],
    "W": [[(0, 6), (1, 0), (2, 4), (3, 0), (4, 6)]],
    "X": [[(0, 6), (4, 0)], [(4, 6), (0, 0)]],
    "Y": [[(0, 6), (2, 3), (4, 6)], [(2, 3), (2, 0)]],
    "Z": [[(0, 6), (4, 6), (0, 0), (4, 0)]],
    "0": [[(1, 0), (0, 1), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1), (3, 0), (1, 0)],
          [(0, 1), (4, 5)]],
    "1": [[(1, 5), (2, 6), (2, 0)], [(1, 0), (3, 0)]],
    "2": [[(0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (0, 0), (4, 0)]],
    "3": [[(0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (3, 3), (2, 3)],
          [(3, 3), (4, 2), (4, 1), (3, 0), (1, 0), (0, 1)]],
    "4": [[(3, 0), (3, 6), (0, 2), (4, 2)]],
    "5": [[(4, 6), (0, 6), (0, 3), (3, 3), (4, 2), (4, 1), (3, 0), (0, 0)]],
    "6": [[(4, 5), (3, 6), (1, 6), (0, 5), (0, 1), (1, 0), (3, 0), (4, 1), (4, 2), (3, 3),
           (0, 3)]],
    "7": [[(0, 6), (4, 6), (1, 0)]],
    "8": [[(1, 3), (0, 4), (0, 5), (1, 6), (3, 6), (4, 5), (4, 4), (3, 3), (1, 3), (0, 2),
           (0, 1), (1, 0), (3, 0), (4, 1), (4, 2), (3, 3)]],
    "9": [[(4, 3), (1, 3), (0, 4), (0, 5), (1, 6), (3, 6), (4, 5), (4, 1), (3, 0), (1, 0)]],
    " ": [],
}
_GLYPH_HEIGHT = 6.0
_GLYPH_ADVANCE = 6.0  # 4 wide plus a gap of 2

PATH_NAMES = ("letter_I", "letter_C", "letter_R", "letter_A", "text:WORD", "square",
              "heart_small", "heart_big", "star", "brush")
_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def text_polyline(text: str) -> np.ndarray:
    """The single-stroke polyline of ``text`` (upper-cased), unit letter height, (n, 2)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"text must be a non-empty string, got {text!r}")
    points: list[tuple[float, float]] = []
    for position, character in enumerate(text.upper()):
        if character not in _GLYPHS:
            known = "".join(sorted(k for k in _GLYPHS if k != " "))
            raise ValueError(f"no glyph for {character!r} in {text!r}; the font has {known!r}")
        for stroke in _GLYPHS[character]:
            points.extend((x + position * _GLYPH_ADVANCE, y) for x, y in stroke)
    return np.asarray(points, dtype=float) / _GLYPH_HEIGHT


def heart_polyline(width: float, height: float, n: int = 64) -> np.ndarray:
    """A heart of the given width and height (m), starting at its top cusp, (n, 2)."""
    t = np.linspace(0.0, 2.0 * np.pi, n)
    x = 16.0 * np.sin(t) ** 3
    y = 13.0 * np.cos(t) - 5.0 * np.cos(2 * t) - 2.0 * np.cos(3 * t) - np.cos(4 * t)
    x = (x - x.min()) / np.ptp(x) * width
    y = (y - y.min()) / np.ptp(y) * height
    return np.stack([x, y], axis=1)


def star_polyline(diameter: float) -> np.ndarray:
    """A closed five-pointed star (outer diameter ``diameter``), (11, 2)."""
    angles = np.pi / 2 + np.arange(11) * np.pi / 5
    radii = np.where(np.arange(11) % 2 == 0, 0.5, 0.5 * 0.382) * diameter
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


def brush_polyline(length: float, strokes: int = 3) -> np.ndarray:
    """Back-and-forth brushing strokes of ``length`` (m), stepping sideways."""
    points = []
    for stroke in range(strokes):
        y = stroke * length / 4.0
        points += [(0.0, y), (length, y), (0.0, y)]
    return np.asarray(points, dtype=float)


def resample_polyline(points, spacing: float) -> np.ndarray:
    """Points along the polyline at most ``spacing`` apart, every corner kept."""
    points = np.asarray(points, dtype=float)
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive length, got {spacing!r}")
    result = [points[0]]
    for start, end in zip(points[:-1], points[1:]):
        length = np.linalg.norm(end - start)
        if length == 0:
            continue
        pieces = int(np.ceil(length / spacing - 1e-9))
        for k in range(1, pieces + 1):
            result.append(start + (end - start) * k / pieces)
    return np.asarray(result)


def _shape_polyline(name: str, size: float) -> np.ndarray:
    if name.startswith("letter_") and len(name) == 8:
        return text_polyline(name[-1]) * size
    if name.startswith("text:"):
        return text_polyline(name[5:]) * size
    if name == "square":
        return np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float) * size
    if name == "heart_small":
        return heart_polyline(5.4e-3, 5.2e-3)
    if name == "heart_big":
        return heart_polyline(12.1e-3, 12.4e-3)
    if name == "star":
        return star_polyline(size)
    if name == "brush":
        return brush_polyline(size)
    raise ValueError(f"unknown path {name!r}; known paths are {PATH_NAMES!r}")


ANCHORS = ("start", "centre")
"""Where :func:`make_path` puts ``offset``: at the first waypoint, or at the
centre of the path's bounding box (so that the hand moves at most half the
path's extent away from where it starts)."""


def make_path(name: str, *, size: float = 0.01, spacing: float = 0.002, plane: str = "xy",
              offset=(0.0, 0.0, 0.0), anchor: str = "start") -> np.ndarray:
    """Waypoint offsets (k, 3) in metres, the first (``anchor="start"``) or the
    bounding-box centre (``anchor="centre"``) at ``offset`` (see module docs)."""
    if anchor not in ANCHORS:
        raise ValueError(f"unknown anchor {anchor!r}; expected one of {ANCHORS!r}")
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a positive length in metres, got {size!r}")
    if plane not in _PLANES:
        raise ValueError(f"unknown plane {plane!r}; expected one of {tuple(_PLANES)!r}")
    offset = np.asarray(offset, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"offset must be 3 finite numbers, got {offset!r}")
    flat = resample_polyline(_shape_polyline(name, size), spacing)
    flat = flat - (flat[0] if anchor == "start" else 0.5 * (flat.min(axis=0) + flat.max(axis=0)))
    # Image coordinates grow downwards (camera y); draw letters upright as seen
    # in the image by flipping the second axis of the xy plane.
    if plane == "xy":
        flat = flat * np.array([1.0, -1.0])
    waypoints = np.zeros((len(flat), 3))
    first, second = _PLANES[plane]
    waypoints[:, first] = flat[:, 0]
    waypoints[:, second] = flat[:, 1]
    return waypoints + offset
