"""``ehcli identify plant``: the simulated plant calibrated to a rig's recordings.

Layer: with :mod:`ehcli.tune`, above the runner (it runs its candidates as
batches through :mod:`ehcli.run`) and the store; the CLI's ``identify``
command calls :func:`ehcli.identify.cli.run_identification`.
"""
