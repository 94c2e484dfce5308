"""The thesis's experiments and the notebooks' preparation steps (top layer, beside reporting
and the CLI): they open rigs with :func:`cflab.open_rig` and combine everything below.

* :mod:`cflab.experiments.prepare` — ensure a data set, load or train the chapter-4 estimator;
* :mod:`cflab.experiments.force_control` — chapter-4 step/levels/sine runs, metrics, gain
  tuning, Figs 4.7/4.8;
* :mod:`cflab.experiments.adaptive_imaging` — §4.2.4 roll/knob sweeps, OOD guard, roll runs.
"""
