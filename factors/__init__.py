"""legfg.factors: one custom GTSAM factor per transition or measurement type.

Each factor is a thin wrapper that binds measurement, keys and noise around a function of
``legfg.models`` (the same function the filters call).  The SLIP factors arrive with the
factor-graph smoother.
"""
