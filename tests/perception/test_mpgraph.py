"""How carma imports MediaPipe: without the plotting library MediaPipe imports eagerly, which
is then imported on first use (a fresh interpreter, so nothing was imported before)."""

from __future__ import annotations

import subprocess
import sys

PROGRAM = """
import sys
from carma.perception.mpgraph import import_mediapipe
mp = import_mediapipe()
assert mp is sys.modules["mediapipe"] and import_mediapipe() is mp
print("pyplot after import:", "matplotlib.pyplot" in sys.modules)
print("matplotlib after import:", "matplotlib" in sys.modules)
from mediapipe.python.solutions import drawing_utils
assert mp.solutions.pose.Pose is not None
figure = drawing_utils.plt.figure  # MediaPipe's own use of pyplot imports the real one
import matplotlib.pyplot as plt
print("same function:", figure is plt.figure, type(plt).__name__)
import matplotlib
print("the real package:", type(matplotlib).__name__, matplotlib.pyplot is plt)
"""


def test_mediapipe_is_imported_without_pyplot_until_it_is_used() -> None:
    out = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=120, check=True)
    assert "pyplot after import: False" in out.stdout, out.stdout + out.stderr
    assert "matplotlib after import: False" in out.stdout, out.stdout + out.stderr
    assert "same function: True module" in out.stdout, out.stdout + out.stderr
    assert "the real package: module True" in out.stdout, out.stdout + out.stderr
