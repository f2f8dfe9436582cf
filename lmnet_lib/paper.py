"""The paper's numbers, typed once (Mandikal et al., 3D-LMNet, BMVC 2018).

The notebooks and the reproduction read them from here; nothing else types
them. All Chamfer / EMD values are the paper's x100 (bounding-box
normalised clouds of 1024 points, ICP-aligned, Euclidean Chamfer with a mean
per direction). Taught in notebooks/03 (Tables 1 and 2), 04 (Variants I and
II) and 05 (Table 4).
"""

from __future__ import annotations

import math

# Table 1 (ShapeNet, 13 categories, mean row): the AE reconstructs the
# ground-truth cloud; the four others reconstruct from one image.
PAPER_TABLE1 = {
    "AE": {"chamfer": 4.46, "emd": 6.53},
    "Baseline": {"chamfer": 5.78, "emd": 9.20},
    "LM-Chamfer": {"chamfer": 5.99, "emd": 7.82},
    "LM-L2": {"chamfer": 5.54, "emd": 7.20},
    "LM-L1": {"chamfer": 5.40, "emd": 7.00},
}

# Table 2, "scaled by 0.01": the L2 and L1 errors between the predicted
# latent z_I and the autoencoder's z_P, per variant.
PAPER_TABLE2 = {
    "LM-Chamfer": {"l2": 56.7, "l1": 14.02},
    "LM-L2": {"l2": 1.32, "l1": 1.34},
    "LM-L1": {"l2": 1.38, "l1": 1.29},
}

# Section 4.3, chairs, one sampled z each: Variant II (the probabilistic
# encoder with the diversity loss) against Variant I. In the paper Variant I
# is the deterministic E_I of Fig. 2b; in this package "Variant I" is always
# our stand-in for it, the probabilistic encoder trained without L_div
# (stage "plm" with lambda 0, run "plm-lambda0"), so the two differ in one
# term (notebooks/05_diversity_loss.ipynb, section 4).
PAPER_VARIANTS = {"Variant I": {"chamfer": 6.48, "emd": 8.10}, "Variant II": {"chamfer": 6.45, "emd": 8.04}}

# Table 4 (Pix3D, real photos): (Chamfer, EMD) per category; mean = mean of
# the three categories.
PAPER_TABLE4 = {
    "PSGN": {"chair": (8.05, 12.55), "sofa": (8.45, 9.16), "table": (10.82, 15.16), "mean": (9.11, 12.29)},
    "Baseline": {"chair": (7.52, 11.17), "sofa": (8.65, 8.87), "table": (11.23, 15.71), "mean": (9.13, 11.92)},
    "3D-LMNet": {"chair": (7.35, 9.14), "sofa": (8.18, 7.22), "table": (11.20, 12.73), "mean": (8.91, 9.70)},
}

# The released code's hyper-parameters (val-iisc/3d-lmnet: train_ae.py,
# train_lm.py, train_plm.py); the paper gives only delta and phi_o (Sec. 4.3:
# 20 and 180 degrees), not lambda or eta. AE_EPOCHS is train_ae.py's default, which its shell
# script does not override; the paper does not say.
RELEASED = {
    "ae_lr": 5e-4,
    "lm_lr": 5e-5,
    "batch_size": 32,
    "ae_epochs": 500,
    "lm_epochs": 50,
    "lambda_div": 5.5,
    "eta": 0.2,
    "delta": math.radians(20.0),
    "phi_o": math.pi,
    "seed": 1024,  # python, numpy and TF are seeded with 1024
}

# The real data's sizes (Sec. 4, Dataset: the 3D-R2N2 renderings and split of 13 ShapeNet categories, 24 views a
# model): models per split, and ShapeNetCore's chairs (6,778), of which the 80 % train split holds about 5,422.
REAL_DATA = {"train_models": 35022, "val_models": 8762, "views": 24, "train_chairs_about": 5422}
