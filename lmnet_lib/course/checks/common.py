"""The building blocks of every exercise check.

- ``ExerciseError``: a failed check; its message says what was expected, on
  which input, and what came back.
- ``call_student``: run the student's function on one input, turning its
  exceptions into an ``ExerciseError`` that names the input.
- ``library_unavailable``: while the student's function runs inside a check,
  the library functions the exercise asks them to write raise
  ``ExerciseError("... the library's version may not be called here")``, so
  a submission that just calls the course's reference cannot pass.

How the guard works. For a Python function, its code object is swapped for
one that raises, so every reference to it is blocked at once: the name in
its module, a ``from lmnet_lib.metrics import chamfer_distance`` in the
notebook, an alias, a default argument, a list holding it, another library
function calling it. A function with a closure, or a builtin (a C function
such as fpsample's), is replaced by name instead, in its module and in every
loaded ``lmnet_lib`` module and the notebook's ``__main__`` namespace where
it is bound. For a class, its ``__init__`` and ``forward`` are replaced, which
also blocks subclasses and instances made earlier. Everything is restored
when the check's call returns, even on an error, so the notebook's own cells
(and the check itself, computing the expected values) use the library as
usual.

What it does not stop: code that copied a function's code object or source
before the check ran, reloads a module, or re-implements the library by
copying its source. The grader restores the instructor's check cells, so a
student cannot edit the check itself, but code in the student's own cells
runs in the same kernel and could patch the check module; see docs/instructors.md,
"For instructors", for what that means and how to sandbox grading.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import sys
import types

import numpy as np
import torch
from torch import nn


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
    try:
        got_array = _as_numpy(got).astype(np.float64)
    except (TypeError, ValueError):
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected an array of numbers, got {type(got).__name__}"
        ) from None
    expected_array = _as_numpy(expected).astype(np.float64)
    if got_array.shape != expected_array.shape:
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected an array of shape {expected_array.shape}, got shape {got_array.shape}"
        )
    if not np.all(np.isfinite(got_array)):
        raise ExerciseError(f"{exercise}: on {on_input}, your answer contains NaN or inf")
    if not np.allclose(got_array, expected_array, rtol=rtol, atol=atol):
        worst = (
            np.unravel_index(np.argmax(np.abs(got_array - expected_array)), got_array.shape) if got_array.ndim else ()
        )
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected {float(np.asarray(expected_array)[worst]):.6g} "
            f"at index {tuple(int(i) for i in worst)}, "
            f"got {float(np.asarray(got_array)[worst]):.6g} "
            f"(largest difference {np.abs(got_array - expected_array).max():.3g})"
        )


def check_close(
    got, expected: float, exercise: str, on_input: str, rel: float = 1e-6, abs_: float = 1e-9, hint: str = ""
) -> float:
    """A scalar answer (a float, a 0-d array or tensor) close to ``expected``; returns it as a float."""
    if got is None:
        raise ExerciseError(f"{exercise}: on {on_input}, your function returned None (did you forget `return`?)")
    try:
        value = float(_as_numpy(got))
    except (TypeError, ValueError):
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected a number, got {type(got).__name__} {tuple(getattr(got, 'shape', ()))}"
        ) from None
    if not (np.isfinite(value) and abs(value - expected) <= max(abs_, rel * abs(expected))):
        raise ExerciseError(f"{exercise}: on {on_input}, expected {expected:.8g}, got {value:.8g}{hint}")
    return value


def single_threaded(check):
    """Run a check with one torch thread (restored afterwards).

    The checks' networks are tiny: on a busy 2-core machine, torch's second
    thread makes each small step tens of times slower, not faster.
    """

    @functools.wraps(check)
    def run(*args, **kwargs):
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return check(*args, **kwargs)
        finally:
            torch.set_num_threads(threads)

    return run


def matching_mistake(got: float, mistakes: dict) -> str:
    """ ": your loss is <mistake>" for the first of ``mistakes`` ({text: value}) whose value equals ``got`` (within a
    relative 1e-4), else "": the checks of a training step name the usual mistake a wrong first loss matches."""
    for text, value in mistakes.items():
        if abs(got - float(value)) <= 1e-4 * max(1.0, abs(float(value))):
            return f": your loss is {text}"
    return ""


def frozen_trained_point_encoder(point_encoder: nn.Module, generator: torch.Generator) -> nn.Module:
    """A 'trained' E_P for a Stage II check: non-trivial BatchNorm running statistics (from ``generator``), frozen."""
    with torch.no_grad():
        for bn in (m for m in point_encoder.modules() if isinstance(m, nn.BatchNorm1d)):
            bn.running_mean.copy_(0.3 * torch.randn(bn.num_features, generator=generator))
            bn.running_var.copy_(0.5 + torch.rand(bn.num_features, generator=generator))
    return point_encoder.requires_grad_(False)


def passed(exercise: str) -> None:
    """Print the line a check shows when everything is right.

    It returns None, so a check cell shows only this printed line (no
    ``Out[...]`` value) in the instructor's and the student's copies alike.
    """
    print(f"{exercise}: all checks passed")


# --------------------------------------------------------------------------- #
# The library is unavailable while the student's code runs
# --------------------------------------------------------------------------- #

_BLOCKED_MESSAGE = (
    "{exercise}: your code called {name}, the library's version of what this exercise asks you "
    "to write; the library's version may not be called here. Write it yourself (numpy, torch, "
    "scipy and the course functions the exercise allows are fine)"
)


def _blocked_function(message: str) -> types.FunctionType:
    """A function raising ExerciseError(message); its code object runs in any module's globals."""
    source = (
        "def _library_unavailable(*args, **kwargs):\n"
        "    raise __import__('lmnet_lib.course.checks.common', fromlist=['ExerciseError'])"
        f".ExerciseError({message!r})\n"
    )
    namespace: dict = {}
    exec(compile(source, "<exercise check: library unavailable>", "exec"), namespace)
    return namespace["_library_unavailable"]


def _name_of(target) -> str:
    module = getattr(target, "__module__", None) or "?"
    return f"{module}.{getattr(target, '__qualname__', getattr(target, '__name__', repr(target)))}"


def _namespaces():
    """Module namespaces a name may be bound in: every loaded lmnet_lib module, fpsample, and __main__."""
    for name, module in list(sys.modules.items()):
        if module is None:
            continue
        if name == "__main__" or name.startswith("lmnet_lib") or name.split(".")[0] in ("fpsample",):
            namespace = getattr(module, "__dict__", None)
            if isinstance(namespace, dict):
                yield namespace


@contextlib.contextmanager
def library_unavailable(exercise: str, *targets, namespaces=()):
    """Within the block, calling any of ``targets`` raises ExerciseError.

    targets: functions or classes (``lmnet_lib.metrics.chamfer_distance``,
    ``lmnet_lib.models.PointEncoder``...); None entries are skipped (an
    optional package that is not installed). namespaces: extra dicts where
    the names may be bound (the tests' stand-in for a notebook's globals).
    Everything is restored on exit.
    """
    undo = []
    try:
        for target in targets:
            if target is None:
                continue
            message = _BLOCKED_MESSAGE.format(exercise=exercise, name=_name_of(target))
            blocked = _blocked_function(message)
            if isinstance(target, type):
                for attribute in ("__init__", "forward"):
                    if attribute in vars(target):
                        original = vars(target)[attribute]
                        setattr(target, attribute, blocked)
                        undo.append(lambda t=target, a=attribute, o=original: setattr(t, a, o))
                continue
            function = inspect.unwrap(target) if isinstance(target, types.FunctionType) else target
            if isinstance(function, types.FunctionType) and not function.__closure__:
                original_code = function.__code__
                function.__code__ = blocked.__code__
                undo.append(lambda f=function, c=original_code: setattr(f, "__code__", c))
                if function is target:
                    continue
            # A builtin, a wrapper or a closure: replace it wherever it is bound by name.
            for namespace in [*_namespaces(), *namespaces]:
                for key, value in list(namespace.items()):
                    if value is target:
                        namespace[key] = blocked
                        undo.append(lambda n=namespace, k=key, v=value: n.__setitem__(k, v))
        yield
    finally:
        for restore in reversed(undo):
            restore()


def call_student(call, exercise: str, on_input: str, blocked=(), returns: bool = True):
    """Run ``call()`` (the student's function on one input) and return its result.

    blocked: library functions/classes unavailable during the call (see
    ``library_unavailable``). NotImplementedError (the released stub) and
    ExerciseError pass through unchanged; any other exception, or a None
    result when ``returns``, becomes an ExerciseError naming the input.
    """
    try:
        with library_unavailable(exercise, *blocked):
            result = call()
    except (NotImplementedError, ExerciseError):
        raise
    except Exception as error:
        raise ExerciseError(
            f"{exercise}: on {on_input}, your function raised {type(error).__name__}: {error}"
        ) from error
    if returns and result is None:
        raise ExerciseError(f"{exercise}: on {on_input}, your function returned None (did you forget `return`?)")
    return result


def expect_value_error(call, exercise: str, on_input: str, reason: str, blocked=()) -> None:
    """The student's function must refuse this input with a ValueError (``reason`` says why)."""
    try:
        with library_unavailable(exercise, *blocked):
            result = call()
    except ValueError:
        return
    except (NotImplementedError, ExerciseError):
        raise
    except Exception as error:
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected ValueError ({reason}), got {type(error).__name__}: {error}"
        ) from error
    raise ExerciseError(f"{exercise}: on {on_input}, expected ValueError ({reason}), got the value {result!r}")
