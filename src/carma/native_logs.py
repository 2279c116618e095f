"""Keep the native libraries' log lines (MediaPipe's absl/glog, TensorFlow Lite) off the terminal.

MediaPipe's C++ code writes to file descriptor 2 directly, from its own threads, at model
load and at the first inference of each graph: ``GLOG_minloglevel`` does not reach absl's
logger, and Python's ``sys.stderr`` never sees those lines. So :func:`filter_native_stderr`
points fd 2 at a pipe and copies what arrives to the real stderr, minus the lines shaped
like native log records; Python's own ``sys.stderr`` (progress bars, errors) is moved to a
copy of the original descriptor and is untouched. A native fatal line (``F…``) still passes:
it explains a crash. Example::

    from carma.native_logs import filter_native_stderr
    restore = filter_native_stderr()   # before MediaPipe is loaded
    ...
    restore()                          # flushes and puts fd 2 back
"""

from __future__ import annotations

import atexit
import contextlib
import io
import os
import re
import sys
import threading
from collections.abc import Callable

#: absl/glog records (``W0000 00:00:1797195463.915103    1984 file.cc:114] …``) but not fatal
#: ones, TensorFlow Lite's ``INFO: …`` lines, absl's pre-initialisation notice, OpenCV's
#: ``[ WARN:0@0.045] global cap_v4l.cpp:913 …`` records and FFmpeg's ``[tcp @ 0x55…] …``
#: (a network stream's URL, credentials included, can be in them; carma says what failed in
#: one line, redacted).
NATIVE_LOG_LINE = re.compile(
    rb"^(?:[IWE]\d{4} \d\d:\d\d:\d+\.\d+\s+\d+ [^\]]*\] "
    rb"|INFO: "
    rb"|\[ ?(?:WARN|ERROR|INFO):\d+@[\d.]+\] global "  # OpenCV's (a camera index that does not open)
    rb"|\[[A-Za-z0-9_]+ @ 0x[0-9a-f]+\] "  # FFmpeg's (a stream that does not answer)
    rb"|WARNING: All log messages before absl::InitializeLog\(\) is called)"
)


def is_native_log_line(line: bytes) -> bool:
    return NATIVE_LOG_LINE.match(line) is not None


def filter_native_stderr() -> Callable[[], None]:
    """Filter native log lines out of fd 2 from now on; returns the function that undoes it.

    Safe to call when fd 2 is not a real descriptor (returns a no-op).
    """
    try:
        sys.stderr.flush()
        real = os.dup(2)
    except (OSError, ValueError, AttributeError):
        return lambda: None
    read_end, write_end = os.pipe()
    os.dup2(write_end, 2)
    os.close(write_end)
    previous = sys.stderr
    # Python's stderr keeps writing to the terminal itself, unbuffered by line like before.
    sys.stderr = io.TextIOWrapper(
        io.FileIO(os.dup(real), "w"), encoding=getattr(previous, "encoding", None) or "utf-8",
        errors="backslashreplace", line_buffering=True, write_through=True,
    )  # fmt: skip

    def pump() -> None:
        with io.FileIO(read_end, "r") as pipe:
            for line in iter(pipe.readline, b""):
                if not is_native_log_line(line):
                    with contextlib.suppress(OSError):
                        os.write(real, line)

    thread = threading.Thread(target=pump, name="carma-native-stderr", daemon=True)
    thread.start()
    done = False

    def restore() -> None:
        nonlocal done
        if done:
            return
        done = True
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(real, 2)  # closes the pipe's last write end: the pump reads to EOF and stops
        thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            sys.stderr.close()
        sys.stderr = previous
        os.close(real)

    atexit.register(restore)
    return restore
