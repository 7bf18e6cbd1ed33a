"""Lab Streaming Layer beside every recording (``armtrack record --lsl``, ``--lsl-in``) and XDF
import; see docs/user-guide/lsl.md.

pylsl (whose wheel ships liblsl) and pyxdf are optional: the ``lsl`` extra installs them, and
they are imported only when an LSL option is used, so the rest of armtrack works without them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from app.errors import UserError

__all__ = ["lsl_minus_monotonic", "require_pylsl", "require_pyxdf"]


def lsl_minus_monotonic(local_clock: Callable[[], float], tries: int = 5) -> float:
    """``local_clock() − time.monotonic()`` (s), from the narrowest of ``tries`` brackets of
    monotonic readings around one local_clock() (a preemption inside one does not count)."""
    best = (float("inf"), 0.0)
    for _ in range(tries):
        a = time.monotonic()
        lsl = local_clock()
        b = time.monotonic()
        best = min(best, (b - a, lsl - (a + b) / 2))
    return best[1]


def require_pylsl() -> Any:
    """The pylsl module, or one UserError line saying how to install it."""
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:  # RuntimeError: liblsl not loadable
        raise UserError(
            f"Lab Streaming Layer needs pylsl ({exc}); install it with pip install 'armtrack[lsl]'"
        ) from None
    return pylsl


def require_pyxdf() -> Any:
    """The pyxdf module, or one UserError line saying how to install it."""
    try:
        import pyxdf
    except ImportError as exc:
        raise UserError(
            f"XDF import needs pyxdf ({exc}); install it with pip install 'armtrack[lsl]'"
        ) from None
    return pyxdf
