"""Input checks shared by every module.

Bad input must fail loudly with a message that names the argument, what it
looked like and what was expected; nothing is broadcast or dropped silently.
Both numpy arrays and torch tensors are accepted.
"""

from __future__ import annotations

import numpy as np
import torch


class NonFiniteError(ValueError, FloatingPointError):
    """NaN or inf where finite numbers are expected.

    A ValueError like every bad input, and a FloatingPointError, so a training
    run whose prediction became NaN is reported as a run that diverged.
    """


def _shape(x) -> tuple:
    return tuple(x.shape)


def check_points(x, name: str, *, batched: bool | None = None, min_points: int = 1) -> tuple:
    """Check that ``x`` is a point cloud and return its shape.

    x: (N, 3) or (B, N, 3), a numpy array or a torch tensor.
    batched: True requires (B, N, 3), False requires (N, 3), None accepts both.
    min_points: the smallest N accepted (empty clouds are always refused).

    Raises ValueError naming ``name`` for a wrong type, rank, last dimension,
    an empty cloud, and NonFiniteError (a ValueError) for a non-finite coordinate.
    """
    if not isinstance(x, (np.ndarray, torch.Tensor)):
        raise ValueError(f"{name}: expected a numpy array or torch tensor of points, got {type(x).__name__}")
    shape = _shape(x)
    ranks = {True: (3,), False: (2,), None: (2, 3)}[batched]
    expected = {True: "(B, N, 3)", False: "(N, 3)", None: "(N, 3) or (B, N, 3)"}[batched]
    if len(shape) not in ranks or shape[-1] != 3:
        raise ValueError(f"{name}: expected shape {expected}, got {shape}")
    if len(shape) == 3 and shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty batch {expected}, got shape {shape}")
    n = shape[-2]
    if n < max(1, min_points):
        raise ValueError(f"{name}: expected at least {max(1, min_points)} points, got shape {shape}")
    finite = torch.isfinite(x).all().item() if isinstance(x, torch.Tensor) else bool(np.isfinite(x).all())
    if not finite:
        raise NonFiniteError(f"{name}: expected finite coordinates, got NaN or inf in an array of shape {shape}")
    return shape


def check_same_batch(x, y, name_x: str, name_y: str) -> None:
    """Check that two clouds are both batched or both single and share B."""
    sx, sy = _shape(x), _shape(y)
    if len(sx) != len(sy):
        raise ValueError(f"{name_x} and {name_y}: expected both (N, 3) or both (B, N, 3), got {sx} and {sy}")
    if len(sx) == 3 and sx[0] != sy[0]:
        raise ValueError(f"{name_x} and {name_y}: expected the same batch size B, got {sx} and {sy}")


def check_positive_int(value, name: str, *, minimum: int = 1) -> int:
    """Check that ``value`` is an integer >= minimum and return it as int."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def check_finite(value, name: str) -> float:
    """``value`` as a float; ValueError naming ``name`` unless it is a finite real number."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real number, got {value!r}") from None
    if not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")
    return value


def check_seed(value, name: str = "seed") -> int:
    """Check that ``value`` is a random seed (an integer >= 0) and return it as int."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name}: expected an integer >= 0, got {value!r}")
    return int(value)


def to_numpy(x, dtype=None) -> np.ndarray:
    """``x`` as a numpy array; a torch tensor is detached (requires_grad is fine) and moved to the CPU."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)
