"""The simulation: plant, sensors, estimator, the sampled loop, replay of recordings.

Layer: imports :mod:`ehcli.plugin` and :mod:`ehcli.config`; never the store,
the analysis or the runner.
"""
