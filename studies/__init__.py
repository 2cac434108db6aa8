"""The study of the seed paper (Pang et al. 2019), built on the rig in :mod:`hil`: the comparison report
(:mod:`studies.report`, its stages :mod:`studies.report_designs`, :mod:`studies.report_runs`,
:mod:`studies.report_data`, :mod:`studies.report_markdown`), the one-run report (:mod:`studies.run_report`),
the paper's gains (:mod:`studies.paper_gains`), the figures (:mod:`studies.figures`),
the fault campaign and soak (:mod:`studies.campaign`), and the sweeps and campaigns on Dask (:mod:`studies.sweep`,
:mod:`studies.campaign_dask`, on :mod:`studies.dask_batch`, :mod:`studies.batch_spec`, :mod:`studies.batch_outputs`).
Nothing below this package imports it."""

import suspension_core  # noqa: F401  (first: the numerics pin, suspension_core.numerics, before numpy)
