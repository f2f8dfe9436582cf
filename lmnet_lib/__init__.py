"""lmnet_lib: the package behind the 3D-LMNet course notebooks (Mandikal et al., BMVC 2018).

The paper's concepts are the top-level modules and the modules of the
``evaluation`` subpackage; read them beside the notebook that teaches them:

==========================  =====================================================
notebook                    modules
==========================  =====================================================
01_point_sampling           ``geometry`` (surface sampling, FPS, the unit box),
                            ``data`` (the ShapeNet renderings on disk)
02_autoencoder              ``models`` (E_P, D_P), ``metrics`` (Chamfer, EMD),
                            ``losses`` (Eq. 1), ``train`` (the loop:
                            ``train_step``, ``fit``)
03_evaluation_protocol      ``metrics`` (Kabsch, ICP, the table protocol,
                            F-score), ``evaluation.scoring`` (thin parts,
                            part recall), ``conventions`` (why Chamfer
                            numbers differ)
04_latent_matching          ``models`` (E_I), ``train`` (``STAGE_TABLE``,
                            ``stage_loss``), ``evaluation.scoring`` (a
                            model's predictions, Tables 1 and 2's numbers),
                            ``evaluation.experiments`` (the items scored,
                            ``evaluate_table1``), ``evaluation.findings``
                            (the findings and one table each),
                            ``evaluation.statistics`` (bootstrap intervals,
                            verdicts), ``paper`` (the paper's numbers)
05_diversity_loss           ``losses`` (L_div), ``models``
                            (``ProbabilisticImageEncoder``)
06_diverse_reconstructions  ``evaluation.scoring`` (sigma and spread by
                            azimuth, back and front views, coverage),
                            ``evaluation.experiments`` (Variant I vs II:
                            ``evaluate_diversity``), ``evaluation.findings``
                            (the spread ratio's table),
                            ``evaluation.statistics`` (intervals over chairs),
                            ``evaluation.ambiguity`` (the ambiguity set:
                            coverage over 60 chairs, the latent mechanism);
                            beyond the paper: ``models``
                            (``MultiHypothesisImageEncoder``), ``losses``
                            (``min_over_heads_l2``)
07_pix3d_evaluation         ``pix3d_records`` (pix3d.json), ``pix3d``
                            (preprocessing, frames, Table 4)
==========================  =====================================================

``config`` holds every setting (network sizes, training schedules, the
reproduction's sizes), passed in, never read from globals. ``frames`` checks
that a dataset's clouds sit in the frame of its images (run when a dataset
is prepared and before a reproduction).

What a student need not read lives in subpackages:

- ``synthetic``   the tiny synthetic ShapeNet / Pix3D the course runs on offline
- ``course``      course settings and cache, plotting, the exercises and their checks
- ``utils``       file writing, paths, validation, the command lines' errors, downloads
- ``pretrained``  the course's published models

and five command lines: ``trainer`` (one stage, with checkpoints, exact
resume and several GPUs), ``reproduce`` (the whole experiment, at course or
paper size), ``evaluate`` (every table for a folder of trained runs,
resumable; its report, ``results.md`` and the figures, is
``evaluation.report``), ``studies`` (the converged models' studies) and
``variant_study`` (Variant I against II over seeds, eta, the multi-hypothesis
matcher).
"""

__version__ = "0.1.0"
