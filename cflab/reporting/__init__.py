"""Reporting: figures (:mod:`~cflab.reporting.plots`), ``figures/REPORT.md`` assembly
(:mod:`~cflab.reporting.report`) and the headless notebook harness
(:mod:`~cflab.reporting.notebooks`)."""
