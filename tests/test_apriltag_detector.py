"""AprilTag detectors are freed without corrupting the heap."""

import gc
import os
import subprocess
import sys
import textwrap

import pytest

from ijpf_drake.apriltag_detector import MakeAprilTagDetector

# Make, use and free detectors in a fresh interpreter whose freed memory glibc
# fills with 0xa5 (MALLOC_PERTURB_): a read of freed memory then yields a
# wild pointer and the process dies at once instead of somewhere later.
_CYCLE = textwrap.dedent(
    """
    import gc
    import numpy as np
    {make}
    image = np.full((480, 640), 255, np.uint8)
    for _ in range(5):
        detector = make(families="tag36h11", nthreads=1)
        assert detector.detect(image) == []
        del detector
        gc.collect()
    print("freed 5 detectors")
    """
)


def _Cycle(make: str) -> subprocess.CompletedProcess:
    environment = dict(os.environ, MALLOC_PERTURB_="165")
    return subprocess.run([sys.executable, "-c", _CYCLE.format(make=make)], env=environment,
                          capture_output=True, text=True, timeout=120)


def test_detectors_from_make_april_tag_detector_are_freed_cleanly():
    result = _Cycle("from ijpf_drake.apriltag_detector import MakeAprilTagDetector as make")
    assert result.returncode == 0, result.stderr
    assert "freed 5 detectors" in result.stdout


class _RecordingLibrary:
    """Forwards to a ctypes library and records the names of the functions called."""

    def __init__(self, library, calls):
        self._library, self._calls = library, calls

    def __getattr__(self, name):
        return _RecordedFunction(getattr(self._library, name), name, self._calls)


class _RecordedFunction:
    def __init__(self, function, name, calls):
        object.__setattr__(self, "_state", (function, name, calls))

    def __setattr__(self, attribute, value):  # restype, argtypes: set on the real function
        setattr(self._state[0], attribute, value)

    def __call__(self, *arguments):
        function, name, calls = self._state
        calls.append(name)
        return function(*arguments)


@pytest.mark.parametrize("family", ["tag36h11", "tag25h9", "tagStandard41h12"])
def test_the_detector_is_destroyed_before_the_families_it_reads(family):
    # apriltag_detector_destroy frees each family's decode table through the
    # family, so the family must still be alive: pupil-apriltags 1.0.4's own
    # __del__ calls these two the other way round.
    calls = []
    detector = MakeAprilTagDetector(families=family, nthreads=1)
    detector.libc = _RecordingLibrary(detector.libc, calls)
    del detector
    gc.collect()
    assert calls == ["apriltag_detector_destroy", f"{family}_destroy"]


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
def test_a_detector_whose_constructor_failed_is_freed_without_error():
    with pytest.raises(Exception, match="Unrecognized tag family"):
        MakeAprilTagDetector(families="tag99h99")
    gc.collect()
