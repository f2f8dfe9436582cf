"""Checks for the notebook exercises, one module per notebook.

A check calls the student's function on a few inputs, compares with the
course's reference implementation, and on a mismatch raises
``ExerciseError`` with a message that says what was expected, on which input,
and what came back, instead of a bare ``AssertionError``.
"""

from lmnet_lib.exercise_checks.common import ExerciseError, check_array_close, check_true, passed

__all__ = ["ExerciseError", "check_array_close", "check_true", "passed"]
