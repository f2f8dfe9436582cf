"""The reproduction script: a quick run on the tiny dataset, and the findings logic."""

import json
import math

import numpy as np
import pytest
import torch

from lmnet_lib.metrics import evaluate
from lmnet_lib.reproduce import (PAPER_TABLE1, PAPER_TABLE2, back_front_masks, back_front_ratio, compute_findings,
                                 latent_errors, main, table1_row)


def test_quick_reproduction_writes_every_table(tiny_dataset, tmp_path):
    out = tmp_path / "results"
    assert main(["--data", str(tiny_dataset), "--out", str(out), "--quick", "--device", "cpu", "--no-progress",
                 "--workers", "1"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["table1"]) == {"AE", "Baseline", "LM-Chamfer", "LM-L2", "LM-L1"}
    for name, values in results["table1"].items():
        assert values["chamfer"] > 0 and values["emd"] > 0
        assert results["paper_table1"][name] == PAPER_TABLE1[name]
    assert set(results["table2"]) == {"LM-Chamfer", "LM-L2", "LM-L1"}
    assert set(results["per_category"]["LM-L1"]) <= {"chair", "sofa", "table"}
    diversity = results["diversity"]
    assert set(diversity["variants"]) == {"Variant I", "Variant II"}
    assert len(diversity["sigma_by_azimuth"]["mean"]) == 12
    assert results["findings"] and all(set(f) == {"finding", "held", "detail"} for f in results["findings"])
    markdown = (out / "results.md").read_text()
    assert "## Findings" in markdown and "paper 5.40" in markdown
    for figure in results["figures"]:
        assert (out / figure).stat().st_size > 0
    assert (out / "runs" / "plm-lambda0" / "best.pt").is_file()


def fake_results(table1, table2, sigma_peak_deg, back_front, variant2=(6.45, 8.04)):
    centres = [float(c) for c in range(0, 360, 30)]
    sigma = [0.2 if c == sigma_peak_deg else 0.01 for c in centres]
    return {
        "table1": {name: {"chamfer": c, "emd": e} for name, (c, e) in table1.items()},
        "table2": {name: {"l1": l1, "l2": l2} for name, (l1, l2) in table2.items()},
        "diversity": {"phi_o_deg": 180.0, "back_front_spread_ratio": back_front,
                      "sigma_by_azimuth": {"centre_deg": centres, "mean": sigma},
                      "variants": {"Variant I": {"chamfer": 6.48, "emd": 8.10}, "Variant II": {"chamfer": variant2[0], "emd": variant2[1]}}},
    }


def test_findings_on_the_papers_own_numbers_all_hold():
    table1 = {name: (v["chamfer"], v["emd"]) for name, v in PAPER_TABLE1.items()}
    table2 = {name: (v["l1"], v["l2"]) for name, v in PAPER_TABLE2.items()}
    findings = compute_findings(fake_results(table1, table2, 180.0, 4.0))
    assert [f["held"] for f in findings] == [True] * len(findings)


def test_findings_that_fail_are_reported_as_not_held():
    table1 = {"AE": (6.0, 8.0), "Baseline": (5.0, 9.0), "LM-Chamfer": (5.5, 7.0), "LM-L2": (5.6, 7.2), "LM-L1": (5.4, 7.5)}
    table2 = {"LM-Chamfer": (2.0, 3.0), "LM-L2": (1.5, 2.0), "LM-L1": (1.4, 2.1)}
    findings = {f["finding"]: f["held"] for f in compute_findings(fake_results(table1, table2, 30.0, 1.2, (6.5, 8.0)))}
    assert not any(findings.values())
    assert len(findings) == 8
    # sigma peaking at 150 deg is within 30 deg of phi_o = 180.
    near = compute_findings(fake_results(table1, table2, 150.0, None))
    by_text = {f["finding"].split(" (")[0]: f for f in near}
    assert by_text["The predicted sigma peaks near phi_o"]["held"] is True
    assert by_text["Sampled reconstructions spread at least 3x more for back views than for front views"]["held"] is None
    assert math.isfinite(float(near[0]["detail"].split()[2]))


def test_table1_row_is_the_mean_of_evaluate_and_splits_by_category():
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(4, 1024, 3, generator=generator)
    pred = gt + 0.02 * torch.randn(4, 1024, 3, generator=generator)
    row = table1_row(pred, gt, categories=["chair", "sofa", "chair", "sofa"], workers=1)
    scores = evaluate(pred, gt, n_points=1024, align=True, seed=0, emd_method="exact", workers=1)
    assert row["items"] == 4
    assert row["chamfer"] == pytest.approx(float(scores["chamfer"].mean()))
    assert row["emd"] == pytest.approx(float(scores["emd"].mean()))
    assert row["per_category"]["chair"]["chamfer"] == pytest.approx(float(scores["chamfer"][[0, 2]].mean()))
    assert row["per_category"]["sofa"]["emd"] == pytest.approx(float(scores["emd"][[1, 3]].mean()))
    with pytest.raises(ValueError, match="categories: expected 4 names"):
        table1_row(pred, gt, categories=["chair"], workers=1)


def test_latent_errors_by_hand():
    z_image = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    z_points = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    errors = latent_errors(z_image, z_points)  # |diff| = 1, 2, 0, 1
    assert errors["l1"] == pytest.approx(100 * 4 / 4)
    assert errors["l2"] == pytest.approx(100 * 6 / 4)


def test_back_and_front_views_wrap_around_the_circle():
    azimuth = np.radians([0.0, 20.0, 350.0, 90.0, 160.0, 200.0, 215.0, 31.0])
    back, front = back_front_masks(azimuth)
    assert back.tolist() == [False, False, False, False, True, True, False, False]
    assert front.tolist() == [True, True, True, False, False, False, False, False]
    values = np.array([1.0, 1.0, 1.0, 7.0, 4.0, 2.0, 9.0, 9.0])
    assert back_front_ratio(values, azimuth) == pytest.approx(3.0)
    assert back_front_ratio(values[:4], azimuth[:4]) is None  # no back views
