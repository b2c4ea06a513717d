"""One way to make a pupil-apriltags ``Detector`` that can be freed safely.

pupil-apriltags 1.0.4 frees a detector's tag families *before* the detector
(``Detector.__del__``), and ``apriltag_detector_destroy`` then reads each
family's decode table from the freed memory and frees it again: the heap is
corrupted every time a detector is garbage-collected, and the process aborts
later, somewhere unrelated ("corrupted size vs. prev_size"; upstream
pupil-labs/apriltags#65, still open). :func:`MakeAprilTagDetector` returns a
subclass whose ``__del__`` destroys in the order the C library's own examples
use: the detector, then its families. Every detector in this project comes
from here (``tests/test_apriltag_detector.py`` records the order of the calls).

    from ijpf_drake.apriltag_detector import MakeAprilTagDetector

    detector = MakeAprilTagDetector(families="tag36h11", nthreads=1)
    detections = detector.detect(grey, estimate_tag_pose=True, camera_params=...,
                                 tag_size=0.03)
"""

from __future__ import annotations

import pupil_apriltags


class _AprilTagDetector(pupil_apriltags.Detector):
    """``pupil_apriltags.Detector`` with the destruction order fixed."""

    def __del__(self):
        detector, self.tag_detector_ptr = getattr(self, "tag_detector_ptr", None), None
        if detector is None:  # the constructor failed before the C detector existed
            return
        self.libc.apriltag_detector_destroy.restype = None
        self.libc.apriltag_detector_destroy(detector)
        for family, pointer in getattr(self, "tag_families", {}).items():
            destroy = getattr(self.libc, f"{family}_destroy")
            destroy.restype = None
            destroy(pointer)
        self.tag_families = {}


def MakeAprilTagDetector(**kwargs) -> pupil_apriltags.Detector:
    """A ``pupil_apriltags.Detector(**kwargs)`` that frees its C memory correctly.

    The keyword arguments are the Detector's own (``families``, ``nthreads``,
    ``quad_decimate``, ``quad_sigma``, ``refine_edges``, ``decode_sharpening``,
    ``debug``).
    """
    return _AprilTagDetector(**kwargs)
