"""auvgraph.sim — the mission simulator.

``currents`` (current fields, seabeds) → ``vehicle`` (autopilot + the truth vehicle on
the thesis model) → ``sensors`` (every stream of FORMAT.md with documented noise) →
``scenarios`` (``SCENARIOS``, ``simulate_scenario``) → ``faults`` (fault injection);
``datasets`` regenerates the shipped missions under ``datasets/``.
"""
