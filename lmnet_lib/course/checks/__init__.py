"""Checks for the notebook exercises, one module per notebook.

A check calls the student's code on a few inputs, with the library's version
of what the exercise asks for made unavailable (``library_unavailable``),
compares with expected values (cases worked out by hand, and the course's
reference implementation computed outside that guard), and on a mismatch
raises ``ExerciseError`` with a message that says what was expected, on which
input, and what came back, instead of a bare ``AssertionError``.

``EXERCISES`` lists every exercise of the course: its notebook, its nbgrader
ids, what it builds, how long it should take and what it is worth. The tests
hold the notebooks to it (the points in the check cell's metadata and the
time and points stated in the exercise's introduction).
"""

from __future__ import annotations

from typing import NamedTuple

from lmnet_lib.course.checks.common import ExerciseError, check_array_close, check_true, library_unavailable, passed

__all__ = ["EXERCISES", "Exercise", "ExerciseError", "check_array_close", "check_true", "library_unavailable", "passed"]


class Exercise(NamedTuple):
    notebook: str  # file name in notebooks/
    number: int  # "Exercise <number>" in that notebook
    title: str
    builds: str  # what the student builds
    minutes: int  # how long it should take
    points: int
    check: str  # "module.function" in lmnet_lib.course.checks
    optional: bool = False

    @property
    def stem(self) -> str:
        return self.notebook.removesuffix(".ipynb")

    @property
    def solution_id(self) -> str:
        return f"{self.stem}_ex{self.number}_solution"

    @property
    def check_id(self) -> str:
        return f"{self.stem}_ex{self.number}_check"


EXERCISES = (
    Exercise(
        "01_point_sampling.ipynb",
        1,
        "uniform points in one triangle",
        "barycentric sampling with the reflection trick, tested for uniformity",
        10,
        2,
        "sampling.check_sample_triangle",
    ),
    Exercise(
        "01_point_sampling.ipynb",
        2,
        "farthest point sampling",
        "greedy FPS with a running minimum (the ground truth's 2048/1024 points)",
        15,
        3,
        "sampling.check_farthest_point_sample",
    ),
    Exercise(
        "02_autoencoder.ipynb",
        1,
        "the point encoder E_P and decoder D_P",
        "PointNet (kernel-1 convs + BatchNorm + ReLU, max-pool) and the FC decoder, as nn.Modules",
        25,
        4,
        "autoencoder.check_point_autoencoder",
    ),
    Exercise(
        "02_autoencoder.ipynb",
        2,
        "Chamfer distance",
        "Eq. 1 and the tables' form with torch.cdist, differentiable",
        15,
        2,
        "autoencoder.check_chamfer",
    ),
    Exercise(
        "02_autoencoder.ipynb",
        3,
        "EMD through an assignment solver",
        "the optimal bijection with scipy's linear_sum_assignment, mean matched distance",
        15,
        2,
        "autoencoder.check_emd",
    ),
    Exercise(
        "03_evaluation_protocol.ipynb",
        1,
        "the Kabsch step",
        "best rotation and translation by SVD, with the reflection fix",
        15,
        2,
        "evaluation_protocol.check_kabsch",
    ),
    Exercise(
        "03_evaluation_protocol.ipynb",
        2,
        "ICP around your Kabsch step",
        "rigid point-to-point ICP: nearest neighbours, Kabsch, composition, stopping rule",
        20,
        3,
        "evaluation_protocol.check_icp",
    ),
    Exercise(
        "03_evaluation_protocol.ipynb",
        3,
        "metric conventions",
        "converting a reported Chamfer number between conventions, refusing when it must be recomputed",
        15,
        2,
        "evaluation_protocol.check_convert",
    ),
    Exercise(
        "04_latent_matching.ipynb",
        1,
        "freeze a module properly",
        "requires_grad off and BatchNorm kept in inference mode through model.train()",
        10,
        2,
        "latent_matching.check_freeze",
    ),
    Exercise(
        "04_latent_matching.ipynb",
        2,
        "the latent-matching training step",
        "frozen E_P gives z_P, E_I trained on L1 (overfit one batch; frozen weights and statistics unchanged)",
        25,
        4,
        "latent_matching.check_latent_matching_step",
    ),
    Exercise(
        "04_latent_matching.ipynb",
        3,
        "the decoder's ceiling for one cloud",
        "Adam on z alone through the frozen D_P, on the training Chamfer, from z_P: the best code D_P has",
        15,
        3,
        "latent_matching.check_optimise_latent",
    ),
    Exercise(
        "05_diversity_loss.ipynb",
        1,
        "the probabilistic image encoder",
        "mean and log-variance heads, sigma = exp(logvar / 2), z = mu + eps * sigma (seeded, gradient to both heads)",
        20,
        3,
        "diversity.check_probabilistic_encoder",
    ),
    Exercise(
        "05_diversity_loss.ipynb",
        2,
        "the diversity loss",
        "the target sigma with a wrapped azimuth difference, and L_div built on it",
        15,
        3,
        "diversity.check_diversity",
    ),
    Exercise(
        "05_diversity_loss.ipynb",
        3,
        "several occluded views (optional)",
        "a mixture of wrapped Gaussian bumps as the target",
        10,
        1,
        "diversity.check_mixture_target",
        True,
    ),
    Exercise(
        "05_diversity_loss.ipynb",
        4,
        "the Variant II training step",
        "Eq. 3: the L2 loss on the sampled z plus lambda L_div, the frozen E_P; sigma rises on back views",
        20,
        3,
        "diversity.check_variant2_step",
    ),
    Exercise(
        "06_diverse_reconstructions.ipynb",
        1,
        "the spread of K samples",
        "the mean table Chamfer over the K(K-1)/2 pairs of an image's sampled reconstructions",
        10,
        2,
        "diverse_reconstructions.check_spread",
    ),
    Exercise(
        "06_diverse_reconstructions.ipynb",
        2,
        "the coverage score",
        "each sample's nearest alternative by the tables' Chamfer, the share of alternatives covered, best-of-K",
        15,
        3,
        "diverse_reconstructions.check_coverage",
    ),
    Exercise(
        "07_pix3d_evaluation.ipynb",
        1,
        "preprocessing a photo",
        "mask -> crop -> resize (longer side 93/128) -> centred padding, pixel-exact",
        20,
        3,
        "pix3d.check_preprocess",
    ),
    Exercise(
        "07_pix3d_evaluation.ipynb",
        3,
        "Table 4 from scratch",
        "the evaluation protocol for one pair (normalise, subsample, ICP or not, CD/EMD x100) and the "
        "per-category table",
        25,
        4,
        "pix3d.check_table4",
    ),
    Exercise(
        "07_pix3d_evaluation.ipynb",
        2,
        "the camera projection",
        "Pix3D's camera: X_cam = R X + t, f = focal_length * W / 32, u and v with their minus signs",
        15,
        3,
        "pix3d.check_project",
    ),
)
