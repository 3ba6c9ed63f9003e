"""The thesis' descent pipeline and the comparison filters (thesis §5.3–5.4).

- :mod:`.kalman`: the 4-state filter of eqs 5.4–5.5 (Figure 5.3 blocks 3 and 5).
- :mod:`.common`: time grid, INS accelerations, OR gate, GPS start state,
  integration to position — what every baseline shares.
- :mod:`.thesis`: blocks 1–5 with Algorithm 1 (``solve``, method ``thesis``).
- :mod:`.comparison`: ``solve_dvl``, ``solve_water_track``, ``solve_model_aided``,
  ``solve_unaided`` (methods ``dvl``, ``water-track``, ``model-aided``, ``unaided``).

Each ``solve(mission, model, options) -> Result`` is registered in
:data:`auvgraph.methods.METHODS`.
"""
