"""Where the course keeps what it generates (datasets, checkpoints, results).

Nothing generated lives in git. Notebooks and scripts take folders as
arguments; this module only supplies the default: ``$LMNET_CACHE`` when set
(CI points it at an empty folder to prove the whole chain from nothing),
otherwise ``~/.cache/lmnet_course``.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(environ=None) -> Path:
    """The course cache folder (created if missing).

    environ: a mapping to read ``LMNET_CACHE`` from (default ``os.environ``).
    """
    environ = os.environ if environ is None else environ
    root = Path(environ.get("LMNET_CACHE") or Path.home() / ".cache" / "lmnet_course").expanduser()
    root.mkdir(parents=True, exist_ok=True)
    return root
