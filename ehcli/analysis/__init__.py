"""What is computed from signals and stored runs: metrics, compare, plot, identify.

Layer: reads runs through :mod:`ehcli.store`; never imports the runner.
"""
