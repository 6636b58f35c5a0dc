"""Running an experiment: batches of cases on executors, written to the store.

Layer: the orchestration above engine, analysis and store.
"""
