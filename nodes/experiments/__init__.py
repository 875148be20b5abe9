"""Experiments that combine the simulator (``drivers.sim``) with the pure cores (``fremen``).

They live under ``nodes`` because the import contracts forbid ``fremen`` from depending on
``drivers``; they import neither zenoh nor rerun, and are pure, seeded functions.

* :mod:`nodes.experiments.sim_localisation`: the simulation accuracy figures of the MCL
  localiser and the patrol mapper (tracking RMSE, global localisation, kidnapping, patrol
  map agreement).
"""
