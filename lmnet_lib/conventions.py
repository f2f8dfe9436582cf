"""Metric conventions: why Chamfer numbers from two papers can be 10x (or 10,000x) apart.

"Chamfer distance" and "EMD" name a family of numbers. Before comparing a
value with a paper's, find out, for both:

1. **normalisation**: are the clouds rescaled first (here: the axis-aligned
   bounding box centred at the origin with its longest side 1), or used in
   the dataset's own units?
2. **points**: how many points are compared (1024 in 3D-LMNet and Pix3D),
   picked how (a random permutation of the prediction)?
3. **alignment**: is the prediction aligned to the ground truth (ICP) first,
   and in which direction?
4. **distance**: Euclidean nearest-neighbour distances, or squared ones?
5. **reduction**: mean or sum over the points of each direction, and how
   the two directions (prediction -> ground truth, ground truth ->
   prediction) are weighted;
6. **scale**: x1, x100 (3D-LMNet's tables), x10000 (PSGN's loss).

Squared distances are about the square of Euclidean ones (0.05 -> 0.0025 at
these scales: 20x smaller), a sum over 1024 points is 1024 x a mean, and the
scale factors differ by 100 or 10,000: each alone is the "10x off" of the
issue trackers. ``CONVENTIONS`` names the ones this course meets; ``score``
computes a pair's Chamfer distance (and EMD) under any of them, and
``convert`` turns a reported number from one convention into another when
that is a pure change of units, refusing (ValueError, saying what differs)
when the number has to be recomputed from the clouds.

The conventions, with where each is defined:

``paper``
    3D-LMNet's tables (Mandikal et al., BMVC 2018, Sec. 4: "All metrics are
    scaled by 100"). The numbers come from the released evaluation, so the
    protocol is ``released`` times 100.
``released``
    The released 3D-LMNet evaluation, github.com/val-iisc/3d-lmnet:
    ``metrics.py`` (the prediction's 2048 points cut to 1024 by
    ``np.random.permutation``; ICP from the ground truth onto the prediction,
    ``utils/icp.py``, then applied to the prediction as ``pred @ R - t``,
    which is not the exact inverse) and ``utils/metrics_utils.py``
    (``scale``: each cloud's bounding box to [-0.5, 0.5] with the longest
    side 1; ``get_chamfer_metrics``: ``reduce_mean(sqrt(d_fwd)) +
    reduce_mean(sqrt(d_bwd))``; ``get_emd_metrics``: an auction matching,
    the mean of the matched Euclidean distances). Values are written to the
    CSV unscaled (``log_values``).
``course``
    This course's ``lmnet_lib.metrics.evaluate``: the paper's protocol, x100,
    but ICP moves the prediction onto the ground truth and applies exactly the
    transform it estimated, and EMD is the exact optimum
    (``linear_sum_assignment``), not an auction.
``pix3d``
    Pix3D's official evaluation, github.com/xingyuansun/pix3d:
    ``eval/eval.py`` (``load_pts_from_list``: bounding box centred at the
    origin, longest side 1; ``--pts_size`` 1024), ``eval/cd/tf_nndistance.py``
    (``_cd_dis``: ``mean(sqrt(dist1)) + mean(sqrt(dist2))``) and
    ``eval/emd/tf_auctionmatch.py`` (``EMD.emd_dis``: the mean Euclidean
    distance after an auction matching). The same Chamfer and EMD as 3D-LMNet
    on 1024 points, but **no ICP** and no x100.
``psgn``
    PSGN's released training and validation loss (Fan et al., CVPR 2017),
    github.com/fanhqme/PointSetGeneration ``depthestimate/train_nn.py``:
    ``nn_distance(pt_gt, x)`` gives **squared** distances, each direction is
    averaged (``reduce_mean``) and combined as
    ``(dists_forward + dists_backward / 2.0) * 10000`` with forward = ground
    truth -> prediction. No normalisation, no alignment; that script
    computes no EMD.
``eq1``
    The paper's Eq. 1 (Sec. 3.1), the autoencoder's training loss as
    written: squared distances, **summed** over the points, the two
    directions added; ``lmnet_lib.metrics.chamfer_distance`` with its
    defaults.
``loss``
    The course's training loss ``lmnet_lib.losses.chamfer_loss``: squared
    distances, mean over the points of each direction, the two directions
    added (Eq. 1 divided by N when both clouds have N points).

The x100 tables of 3D-LMNet and Pix3D's own numbers cannot be converted
into each other: one aligns with ICP and the other does not, so the value
must be recomputed from the clouds (``score``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from lmnet_lib.geometry import normalize_unit_box
from lmnet_lib.metrics import emd, icp

ALIGNMENTS = (None, "icp", "icp-released")
REDUCTIONS = ("mean", "sum")


@dataclass(frozen=True)
class Convention:
    """How one paper or code base turns a (prediction, ground truth) pair into a number.

    Args (fields):
        name: the convention's name (a key of ``CONVENTIONS``).
        normalize: "unit_box" (each cloud's bounding box centred, longest side 1) or None.
        n_points: points compared (the prediction, and a larger ground truth, are
            cut to it by a random permutation), or None (the clouds as given).
        align: None; "icp" (ICP moves the prediction onto the ground truth and
            applies the transform it found); "icp-released" (the released 3D-LMNet
            code: ICP from the ground truth onto the prediction, then ``pred @ R - t``).
        squared: squared nearest-neighbour distances instead of Euclidean ones.
        reduction: "mean" or "sum" over the points of each direction.
        weights: (prediction -> ground truth, ground truth -> prediction) weights
            of the two directions.
        scale: the factor the reported number carries (100 for "x100").
        emd: "exact", "auction" or None (no EMD in this convention); EMD is
            always the mean Euclidean distance of the matched pairs, times ``scale``.
        source: where the convention is defined.

    Raises:
        ValueError: an unknown normalize, align or reduction, or not two weights.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 4.
    """

    name: str
    normalize: str | None
    n_points: int | None
    align: str | None
    squared: bool
    reduction: str
    weights: tuple
    scale: float
    emd: str | None
    source: str

    def __post_init__(self):
        if self.normalize not in (None, "unit_box"):
            raise ValueError(f"normalize: expected None or 'unit_box', got {self.normalize!r}")
        if self.align not in ALIGNMENTS:
            raise ValueError(f"align: expected one of {ALIGNMENTS}, got {self.align!r}")
        if self.reduction not in REDUCTIONS:
            raise ValueError(f"reduction: expected 'mean' or 'sum', got {self.reduction!r}")
        if len(self.weights) != 2:
            raise ValueError(f"weights: expected two direction weights, got {self.weights!r}")

    def describe(self) -> str:
        """One line: what the number is.

        Returns:
            str, "<name>: normalisation, points, alignment, distances, scale".
        """
        distance = "squared" if self.squared else "Euclidean"
        pred_gt, gt_pred = self.weights
        combine = "summed" if (pred_gt, gt_pred) == (1.0, 1.0) else f"{pred_gt:g} x pred->gt + {gt_pred:g} x gt->pred"
        parts = [
            "unit-box normalised" if self.normalize else "unnormalised",
            f"{self.n_points} points" if self.n_points else "all points",
            {
                None: "no alignment",
                "icp": "ICP (prediction onto ground truth)",
                "icp-released": "ICP (released: ground truth onto prediction, pred @ R - t)",
            }[self.align],
            f"{distance} NN distances, {self.reduction} per direction, directions {combine}",
            f"x{self.scale:g}",
        ]
        return f"{self.name}: " + ", ".join(parts)


CONVENTIONS = {
    "paper": Convention(
        "paper",
        "unit_box",
        1024,
        "icp-released",
        False,
        "mean",
        (1.0, 1.0),
        100.0,
        "auction",
        "3D-LMNet paper, Sec. 4 (tables scaled by 100); the protocol of val-iisc/3d-lmnet metrics.py",
    ),
    "released": Convention(
        "released",
        "unit_box",
        1024,
        "icp-released",
        False,
        "mean",
        (1.0, 1.0),
        1.0,
        "auction",
        "val-iisc/3d-lmnet metrics.py and utils/metrics_utils.py (values logged unscaled)",
    ),
    "course": Convention(
        "course", "unit_box", 1024, "icp", False, "mean", (1.0, 1.0), 100.0, "exact", "lmnet_lib.metrics.evaluate"
    ),
    "pix3d": Convention(
        "pix3d",
        "unit_box",
        1024,
        None,
        False,
        "mean",
        (1.0, 1.0),
        1.0,
        "auction",
        "xingyuansun/pix3d eval/eval.py, eval/cd/tf_nndistance.py, eval/emd/tf_auctionmatch.py",
    ),
    "psgn": Convention(
        "psgn",
        None,
        None,
        None,
        True,
        "mean",
        (0.5, 1.0),
        10000.0,
        None,
        "fanhqme/PointSetGeneration depthestimate/train_nn.py",
    ),
    "eq1": Convention("eq1", None, None, None, True, "sum", (1.0, 1.0), 1.0, None, "3D-LMNet paper, Eq. 1"),
    "loss": Convention("loss", None, None, None, True, "mean", (1.0, 1.0), 1.0, None, "lmnet_lib.losses.chamfer_loss"),
}


def get(convention) -> Convention:
    """A Convention from itself or its name.

    Args:
        convention: a ``Convention`` or a key of ``CONVENTIONS``.

    Returns:
        The ``Convention``.

    Raises:
        ValueError: an unknown name.
    """
    if isinstance(convention, Convention):
        return convention
    if convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {sorted(CONVENTIONS)}, got {convention!r}")
    return CONVENTIONS[convention]


def _cloud(points, name: str) -> np.ndarray:
    if hasattr(points, "detach"):
        points = points.detach().cpu().numpy()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"{name}: expected an (N, 3) point cloud, got shape {points.shape}")
    return points


def _released_icp(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """The released alignment: ICP taking gt onto pred (p ~ R g + t), applied to pred as pred @ R - t."""
    _, transform = icp(gt, pred)
    rotation, translation = transform[:3, :3], transform[:3, 3]
    return pred @ rotation - translation


def prepare(pred, gt, convention, seed: int = 0, subsample: bool = True):
    """The two clouds as the convention compares them: normalised, cut to n_points, aligned.

    Args:
        pred: (N, 3) numpy array or tensor, the prediction.
        gt: (M, 3) numpy array or tensor, the ground truth.
        convention: a ``Convention`` or its name.
        seed: the random permutations (prediction first, then a ground truth
            larger than n_points).
        subsample: False keeps the clouds as given (for small hand-made
            examples).

    Returns:
        (pred, gt) float64 arrays, (n_points, 3) each when the convention cuts
        them.

    Raises:
        ValueError: a cloud with fewer points than the convention compares.

    For the "paper" convention: the renormalisation, subsampling and ICP of
    Sec. 4 of the paper (Evaluation Methodology), as the released code does
    them.
    """
    convention = get(convention)
    pred, gt = _cloud(pred, "pred"), _cloud(gt, "gt")
    if convention.normalize == "unit_box":
        pred, gt = normalize_unit_box(pred), normalize_unit_box(gt)
    if subsample and convention.n_points:
        rng = np.random.default_rng(seed)
        for name in ("pred", "gt"):
            cloud = pred if name == "pred" else gt
            if len(cloud) < convention.n_points:
                raise ValueError(
                    f"{name}: the {convention.name} convention compares {convention.n_points} points, "
                    f"got a cloud of {len(cloud)}"
                )
            if len(cloud) > convention.n_points:
                cloud = cloud[rng.permutation(len(cloud))[: convention.n_points]]
            pred, gt = (cloud, gt) if name == "pred" else (pred, cloud)
    if convention.align == "icp":
        pred = icp(pred, gt)[0]
    elif convention.align == "icp-released":
        pred = _released_icp(pred, gt)
    return pred, gt


def chamfer_terms(pred: np.ndarray, gt: np.ndarray, squared: bool) -> tuple:
    """Nearest-neighbour distances in both directions, squared if asked.

    Args:
        pred: (N, 3) float array.
        gt: (M, 3) float array.
        squared: square the distances.

    Returns:
        (pred -> gt (N,), gt -> pred (M,)) float arrays.
    """
    pred_to_gt = cKDTree(gt).query(pred, k=1)[0]
    gt_to_pred = cKDTree(pred).query(gt, k=1)[0]
    if squared:
        pred_to_gt, gt_to_pred = pred_to_gt**2, gt_to_pred**2
    return pred_to_gt, gt_to_pred


def score(pred, gt, convention, seed: int = 0, subsample: bool = True) -> dict:
    """A pair's Chamfer distance (and EMD, where the convention has one) as ``convention`` reports it.

    Args:
        pred: (N, 3) numpy array or tensor, the prediction.
        gt: (M, 3) numpy array or tensor, the ground truth.
        convention: a ``Convention`` or its name.
        seed, subsample: as in ``prepare``.

    Returns:
        {"chamfer": float, "emd": float or None}.

    The "auction" EMD is computed with ``lmnet_lib.metrics.emd(method="auction")``
    (within diameter/1000 of the optimum), "exact" with the optimal assignment.
    EMD (Eq. 4 of the paper, as a mean) needs the same number of points in both
    clouds (ValueError otherwise).
    """
    convention = get(convention)
    pred, gt = prepare(pred, gt, convention, seed, subsample)
    pred_to_gt, gt_to_pred = chamfer_terms(pred, gt, convention.squared)
    reduce = np.mean if convention.reduction == "mean" else np.sum
    w_pred, w_gt = convention.weights
    chamfer = convention.scale * (w_pred * float(reduce(pred_to_gt)) + w_gt * float(reduce(gt_to_pred)))
    earth = None
    if convention.emd is not None:
        if len(pred) != len(gt):
            raise ValueError(f"pred and gt: EMD needs the same number of points, got {len(pred)} and {len(gt)}")
        earth = convention.scale * float(emd(pred, gt, method=convention.emd))
    return {"chamfer": chamfer, "emd": earth}


PROTOCOL_FIELDS = ("normalize", "n_points", "align", "squared")


def convert(value: float, source, target, n_points: int | None = None) -> float:
    """A Chamfer value reported in ``source``'s convention, expressed in ``target``'s.

    Args:
        value: the reported number.
        source: the convention it is reported in (a ``Convention`` or its name).
        target: the convention to express it in.
        n_points: N, the size of both clouds; needed when one convention sums
            over the points and the other averages.

    Returns:
        The value in ``target``'s units, a float.

    Raises:
        ValueError: naming what differs, when the number has to be recomputed
            from the clouds.

    Possible only when the two conventions compare the same clouds the same
    way (normalisation, number of points, alignment, squared or not) and
    differ in units: the scale, mean vs sum per direction (a factor N, so
    ``n_points`` must give the size of both clouds), and direction weights
    that differ by one common factor.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 4.
    """
    source, target = get(source), get(target)
    for field in PROTOCOL_FIELDS:
        if getattr(source, field) != getattr(target, field):
            raise ValueError(
                f"{source.name} -> {target.name}: the conventions differ in {field} "
                f"({getattr(source, field)!r} vs {getattr(target, field)!r}); recompute the value from the clouds"
            )
    ratios = [t / s for s, t in zip(source.weights, target.weights)]
    if not np.isclose(ratios[0], ratios[1]):
        raise ValueError(
            f"{source.name} -> {target.name}: the two directions are weighted {source.weights} vs {target.weights}, "
            "not by one common factor; recompute the value from the clouds (or from its two directions)"
        )
    factor = target.scale / source.scale * ratios[0]
    if source.reduction != target.reduction:
        if (
            n_points is None
            or isinstance(n_points, bool)
            or not isinstance(n_points, (int, np.integer))
            or n_points < 1
        ):
            raise ValueError(
                f"{source.name} -> {target.name}: from a {source.reduction} to a {target.reduction} over the points "
                f"needs n_points (the size of both clouds), got {n_points!r}"
            )
        factor *= n_points if target.reduction == "sum" else 1.0 / n_points
    return float(value) * factor
