"""The building blocks of every exercise check: useful failure messages."""

from __future__ import annotations

import numpy as np


class ExerciseError(AssertionError):
    """An exercise check failed; the message tells the student why."""


def _as_numpy(value):
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def check_true(condition: bool, exercise: str, message: str) -> None:
    """Raise ExerciseError("<exercise>: <message>") unless ``condition``."""
    if not condition:
        raise ExerciseError(f"{exercise}: {message}")


def check_array_close(got, expected, exercise: str, on_input: str, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    """Compare an answer with the expected array; say where and how they differ."""
    if got is None:
        raise ExerciseError(f"{exercise}: on {on_input}, your function returned None (did you forget `return`?)")
    got_array, expected_array = _as_numpy(got), _as_numpy(expected)
    if got_array.shape != expected_array.shape:
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected an array of shape {expected_array.shape}, got shape {got_array.shape}"
        )
    if not np.all(np.isfinite(got_array)):
        raise ExerciseError(f"{exercise}: on {on_input}, your answer contains NaN or inf")
    if not np.allclose(got_array, expected_array, rtol=rtol, atol=atol):
        worst = np.unravel_index(np.argmax(np.abs(got_array - expected_array)), got_array.shape) if got_array.ndim else ()
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected {float(np.asarray(expected_array)[worst]):.6g} at index {tuple(int(i) for i in worst)}, "
            f"got {float(np.asarray(got_array)[worst]):.6g} (largest difference {np.abs(got_array - expected_array).max():.3g})"
        )


def passed(exercise: str) -> None:
    """Print the line a check shows when everything is right.

    It returns None, so a check cell shows only this printed line (no
    ``Out[...]`` value) in the instructor's and the student's copies alike.
    """
    print(f"{exercise}: all checks passed")


def call_student(call, exercise: str, on_input: str):
    """Run ``call()`` (the student's function on one input) and return its result.

    NotImplementedError (the released stub) passes through unchanged; any other
    exception, or a None result, becomes an ExerciseError naming the input.
    """
    try:
        result = call()
    except (NotImplementedError, ExerciseError):
        raise
    except Exception as error:
        raise ExerciseError(f"{exercise}: on {on_input}, your function raised {type(error).__name__}: {error}") from error
    if result is None:
        raise ExerciseError(f"{exercise}: on {on_input}, your function returned None (did you forget `return`?)")
    return result
