"""Scoring trained models the paper's way: Tables 1 and 2, diversity, the findings.

One concept per module, read beside the notebook that teaches it:

- ``evaluation.scoring``      each number of the tables: a model's predictions
  (``predict_split``), one Table 1 entry (``table1_row``), the latent errors
  of Table 2, the decoder's ceiling (``decoder_ceiling``), thin parts, sigma and spread by azimuth, back / front views,
  coverage (notebooks 03, 04 and 06)
- ``evaluation.statistics``   bootstrap intervals and the verdict they give
  (notebooks 04 and 06)
- ``evaluation.findings``     the paper's findings, each defined once (``FINDINGS``),
  checked (``compute_findings``) and one table each (notebooks 04 and 06)
- ``evaluation.experiments``  the items scored, and the whole experiments
  (``evaluate_table1``, ``evaluate_diversity``) (notebooks 04 and 06)
- ``evaluation.ambiguity``    the ambiguity set (chairs whose back view hides
  the base or the arms): coverage and best-of-K of Variant I and II on it,
  and the latent mechanism (``ambiguity_study``, ``latent_spread``)

Every name is importable from ``lmnet_lib.evaluation`` itself.
"""

from lmnet_lib.evaluation.ambiguity import (
    AMBIGUITY_GENERATION,
    AMBIGUITY_SEED,
    PER_ATTRIBUTE,
    ambiguity_study,
    image_coverage,
    latent_samples,
    latent_spread,
    mechanism_summary,
    paired_over_chairs,
    select_ambiguous,
    study_verdicts,
    summarize_over_chairs,
)
from lmnet_lib.evaluation.experiments import (
    EVAL_POINTS,
    evaluate_diversity,
    evaluate_table1,
    load_splits,
    per_category_subset,
    table1_indices,
    table_ground_truth,
    variant_scores,
    view_subset,
)
from lmnet_lib.evaluation.findings import (
    FINDINGS,
    TABLE1_ORDERINGS,
    Finding,
    compute_findings,
    format_finding_table,
    format_latent_table,
    format_ordering_table,
    format_spread_ratio_table,
    latent_table,
    ordering_table,
    spread_ratio_table,
)
from lmnet_lib.evaluation.scoring import (
    CEILING_STEPS,
    FRONT_BACK_HALF_WIDTH,
    FSCORE_TAUS,
    LEG_CATEGORIES,
    LOW_ZONE,
    OURS,
    TABLE1_STAGES,
    SplitPrediction,
    azimuth_bins,
    back_front_masks,
    back_front_means,
    back_front_ratio,
    back_front_ratio_interval,
    coverage_scores,
    decoder_ceiling,
    hidden_attribute_coverage,
    icp_direction_effect,
    latent_errors,
    low_zone_recall,
    mean_pairwise_chamfer,
    null_space_errors,
    part_recall_table,
    predict_split,
    table1_row,
    thin_part_scores,
)
from lmnet_lib.evaluation.statistics import (
    CONFIDENCE,
    bootstrap_interval,
    cluster_bootstrap_interval,
    intervals_verdict,
    t_interval,
    verdict,
)

__all__ = [
    "t_interval",
    # scoring
    "CEILING_STEPS",
    "FRONT_BACK_HALF_WIDTH",
    "FSCORE_TAUS",
    "LEG_CATEGORIES",
    "LOW_ZONE",
    "OURS",
    "TABLE1_STAGES",
    "SplitPrediction",
    "azimuth_bins",
    "back_front_masks",
    "back_front_means",
    "back_front_ratio",
    "back_front_ratio_interval",
    "coverage_scores",
    "decoder_ceiling",
    "hidden_attribute_coverage",
    "icp_direction_effect",
    "latent_errors",
    "low_zone_recall",
    "mean_pairwise_chamfer",
    "null_space_errors",
    "part_recall_table",
    "predict_split",
    "table1_row",
    "thin_part_scores",
    # statistics
    "CONFIDENCE",
    "bootstrap_interval",
    "cluster_bootstrap_interval",
    "intervals_verdict",
    "verdict",
    # findings
    "FINDINGS",
    "TABLE1_ORDERINGS",
    "Finding",
    "compute_findings",
    "format_finding_table",
    "format_latent_table",
    "format_ordering_table",
    "format_spread_ratio_table",
    "latent_table",
    "ordering_table",
    "spread_ratio_table",
    # experiments
    "EVAL_POINTS",
    "evaluate_diversity",
    "evaluate_table1",
    "load_splits",
    "per_category_subset",
    "table1_indices",
    "table_ground_truth",
    "variant_scores",
    "view_subset",
    # ambiguity
    "AMBIGUITY_GENERATION",
    "AMBIGUITY_SEED",
    "PER_ATTRIBUTE",
    "ambiguity_study",
    "image_coverage",
    "latent_samples",
    "latent_spread",
    "mechanism_summary",
    "paired_over_chairs",
    "select_ambiguous",
    "study_verdicts",
    "summarize_over_chairs",
]
