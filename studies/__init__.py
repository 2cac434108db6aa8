"""The study of the seed paper (Pang et al. 2019), built on the rig in :mod:`hil`: the comparison report
(:mod:`studies.report`, its stages :mod:`studies.report_designs`, :mod:`studies.report_runs`,
:mod:`studies.report_data`, :mod:`studies.report_markdown`), the one-run report (:mod:`studies.run_report`),
the paper's gains (:mod:`studies.paper_gains`), the figures (:mod:`studies.figures`)
and the fault campaign and soak (:mod:`studies.campaign`).  Nothing below this package imports it."""
