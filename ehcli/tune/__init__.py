"""``ehcli tune``: gains found by CMA-ES, each generation one set of batches of cases.

- :mod:`ehcli.tune.spec`: the ``[tune]`` table.
- :mod:`ehcli.tune.problem`: the experiment tuned, its scenarios and replicates.
- :mod:`ehcli.tune.search`: the ask-and-tell loop and the scoring of candidates.
- :mod:`ehcli.tune.output`: trials.parquet, best.toml, convergence.png, tune.json.
"""
