"""legfg.problems: simulators and recorded-data loaders, each producing a typed Dataset.

- :mod:`legfg.problems.slip_hopper` — exact hybrid SLIP running (seed 000 / seed 002).
"""
