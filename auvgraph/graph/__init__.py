"""auvgraph.graph: the factor-graph smoother (assembly, batch LM with QR, online iSAM2).

``solve(mission, model, options)`` (in :mod:`auvgraph.graph.smoother`) is the
``--method graph`` entry point; :func:`build_graph` assembles the factors and
:class:`GraphConfig` holds every noise parameter.
"""

from auvgraph.graph.config import GraphConfig

__all__ = ["GraphConfig"]
