"""How many threads the numerical libraries get: chosen once a process, at the CLI's
entry (``bunraku.cli.main``), before any of them is loaded (they read their settings
from the environment when they load).

Measured on 2 shared CPU cores (``docs/stack.md``, "Threads"): with one other process
busy on one core, PyTorch's default (one OpenMP thread a core, each spinning between
parallel regions) made ``bunraku rig`` on the 640 px example take 43 s where one thread
took 5.9 s: the spinning threads fight the other process and each other, and every
parallel region waits for the slowest. The policy:

- threads: the cores this process may run on (``os.sched_getaffinity``: a container's
  or ``taskset``'s share, not the machine's);
- an idle OpenMP thread sleeps at once instead of spinning (``OMP_WAIT_POLICY=PASSIVE``,
  ``KMP_BLOCKTIME=0`` for an Intel OpenMP), so a busy core costs its share and no more;
- the same count for PyTorch's intra-op pool (``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``),
  NumPy's OpenBLAS (``OPENBLAS_NUM_THREADS``) and OpenCV (``OPENCV_FOR_THREADS_NUM``).

``BUNRAKU_THREADS``: a whole number N > 0 uses N threads; 0 leaves every library its
own default (no policy at all); unset, empty or ``auto``: the policy. A variable the
user has set (``OMP_NUM_THREADS=...``) is kept as it is. The trainers that take
``--threads`` set PyTorch's count themselves and keep it.

Imports nothing but ``os``, ``sys`` and ``bunraku.errors``: ``bunraku --help`` loads no
numerical library. ``COUNT_VARS`` and ``WAIT_VARS`` are also what ``bunraku bench`` pins
its one-thread workers with.
"""

from __future__ import annotations

import os
import sys

from bunraku.errors import UserError

ENV = "BUNRAKU_THREADS"
#: The thread counts each library reads when it loads.
COUNT_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")
#: Idle threads sleep rather than spin (GNU and Intel OpenMP).
WAIT_VARS = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}

_chosen: int | None = None


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def parse_override(value: str | None) -> int | None:
    """``BUNRAKU_THREADS``'s value: None for the policy (unset, empty, ``auto``), 0 for
    the libraries' own defaults, else the thread count. A ``UserError`` otherwise."""
    v = (value or "").strip().lower()
    if v in ("", "auto"):
        return None
    if v.isdigit():
        return int(v)
    raise UserError(f"{ENV}={value}: expected a whole number of threads, 0 (the libraries' defaults) or auto")


def choose(cores: int, override: int | None = None) -> int:
    """The thread count: ``override`` if given (``parse_override``), else ``cores``."""
    if override is not None:
        return override
    return max(1, cores)


def plan(environ: dict[str, str], cores: int) -> tuple[int, dict[str, str]]:
    """(threads, the variables to add to ``environ``): those it lacks, never replacing
    the user's. threads 0: nothing to add (the libraries' defaults)."""
    n = choose(cores, parse_override(environ.get(ENV)))
    if n == 0:
        return 0, {}
    want = {k: str(n) for k in COUNT_VARS} | WAIT_VARS
    return n, {k: v for k, v in want.items() if k not in environ}


def configure(environ=None) -> int:
    """Apply the policy to this process (once; later calls return the first choice):
    set the variables ``plan`` adds, and for a library already loaded (a caller that
    imported PyTorch or OpenCV first), set its count directly. Returns the thread count
    (0: the libraries' defaults)."""
    global _chosen
    if _chosen is not None:
        return _chosen
    environ = os.environ if environ is None else environ
    n, add = plan(environ, available_cores())
    environ.update(add)
    if n and "torch" in sys.modules and "OMP_NUM_THREADS" in add:
        sys.modules["torch"].set_num_threads(n)
    if n and "cv2" in sys.modules and "OPENCV_FOR_THREADS_NUM" in add:
        sys.modules["cv2"].setNumThreads(n)
    _chosen = n
    return n
