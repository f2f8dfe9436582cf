"""What the command-line tools share: exit codes, one-line errors, checked options.

Every CLI of the course (``data_scripts/*.py``, ``python -m lmnet_lib.trainer``,
``python -m lmnet_lib.reproduce``, ``python -m lmnet_lib.pix3d``) ends with

- 0 (``EXIT_OK``) on success,
- 1 (``EXIT_DATA``) for a problem in the data: a dataset, split file,
  pix3d.json or checkpoint that is damaged, incomplete or empty, a layout
  check that found problems, a training run whose loss became non-finite;
- 2 (``EXIT_USAGE``) for a usage or input error: a bad option value, a path
  that does not exist, is a file or is not writable, a source (download or
  archive) that cannot be used.

and prints a single ``error: ...`` line on stderr that names the file,
record or option and says what was expected. Errors in the data are raised
as ``DataError`` (a ValueError) or ``DataFileNotFound`` (a FileNotFoundError),
so library callers catch them as before and the CLIs can tell them apart.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

EXIT_OK, EXIT_DATA, EXIT_USAGE = 0, 1, 2


class DataProblem(Exception):
    """Marks an error in the data rather than in the command: exit status 1."""


class DataError(ValueError, DataProblem):
    """A data file has unexpected contents (a malformed or empty split, a damaged checkpoint, ...)."""


class DataFileNotFound(FileNotFoundError, DataProblem):
    """A file the dataset's layout needs is missing."""


class UsageError(ValueError):
    """A bad option or argument value: exit status 2."""


def one_line(message) -> str:
    """``message`` with its lines joined, so an error is always a single line."""
    return " ".join(part.strip() for part in str(message).splitlines() if part.strip())


def exit_code(error: BaseException) -> int:
    """The exit status for an error: 1 for data problems and a diverged run, 2 otherwise.

    A diverged run is a FloatingPointError: the training loop's "the loss
    became nan at step N", or ``validation.NonFiniteError`` on a NaN prediction.
    """
    return EXIT_DATA if isinstance(error, (DataProblem, FloatingPointError)) else EXIT_USAGE


def report(error, prefix: str = "") -> int:
    """Print ``error: <prefix><message>`` as one line on stderr; return its exit status."""
    print(f"error: {prefix}{one_line(error)}", file=sys.stderr)
    return exit_code(error)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (exit status 2) instead of the whole usage text."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"error: {self.prog}: {one_line(message)} (see --help)\n")


# --------------------------------------------------------------------------- #
# Option types for argparse: the message names the option (argparse adds it)
# --------------------------------------------------------------------------- #


def int_at_least(minimum: int):
    """An argparse type: an integer >= minimum."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def sha256_hex(text: str) -> str:
    """An argparse type: a SHA-256 digest, 64 hex digits (returned in lower case)."""
    digest = text.strip().lower()
    if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise argparse.ArgumentTypeError(f"expected 64 hex digits, got {text!r}")
    return digest


def gibibytes(text: str) -> int:
    """An argparse type: a size in GiB (a number > 0, e.g. 0.5), returned in bytes."""
    return max(1, int(positive_float(text) * 2**30))


# --------------------------------------------------------------------------- #
# Folders named on the command line
# --------------------------------------------------------------------------- #


def check_input_folder(path, option: str) -> Path:
    """``path`` must be an existing folder; UsageError naming ``option`` otherwise."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{option}: {path} does not exist")
    if not path.is_dir():
        raise UsageError(f"{option}: {path} is a file, expected a folder")
    return path


def check_output_folder(path, option: str) -> Path:
    """Create ``path`` if needed and check that files can be written in it; UsageError naming ``option``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: {path} is a file, expected a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):  # a real write: os.access is wrong for root and some mounts
            pass
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise UsageError(f"{option}: cannot write in {path} ({reason}); expected a writable folder") from None
    return path


def print_problems(problems: list, limit: int) -> None:
    """Print "N problem(s):" and the first ``limit`` problems, one per line, then how many more there are."""
    print(f"{len(problems)} problem(s):")
    for problem in problems[:limit]:
        print(f"  {problem}")
    if len(problems) > limit:
        print(f"  ... and {len(problems) - limit} more")
