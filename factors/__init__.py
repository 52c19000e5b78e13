"""legfg.factors: one custom GTSAM factor per transition or measurement type.

Each factor is a thin wrapper that binds measurement, keys and noise around a function of
``legfg.models`` (the same function the filters call), through
:func:`legfg.factors.base.custom_factor`.  SLIP factors (seed 000):

- :func:`legfg.factors.flight.flight_factor` — exact ballistic flight, eq. (5);
- :func:`legfg.factors.stance.stance_factor` — AAM (undamped/damped) or CAM stance;
- :func:`legfg.factors.events.touchdown_factor`, :func:`~legfg.factors.events.liftoff_factor`
  — the change of chart at the events;
- :func:`legfg.factors.measurement.state_factor` — OSM / RSM / ESM readings;
- :func:`legfg.factors.measurement.time_of_flight_factor` — ESMt.

:func:`legfg.factors.base.linearize_numerically` checks any factor's Jacobians by central
differences through ``Values.retract``.
"""
