"""auvgraph: factor-graph re-localisation of AUVs without DVL bottom lock.

The data flow through the package follows its folders:
``io`` (format, validation) -> ``sim`` (scenarios, sensors) -> ``model``
(hydrodynamics, identification, calibration) -> ``graph`` (keyframes, layers,
factor assembly, batch and online solvers) and ``baselines`` (the thesis
pipeline and the comparison filters) -> ``evaluate`` -> ``viz`` -> ``cli``.
"""

__version__ = "0.1.0"
