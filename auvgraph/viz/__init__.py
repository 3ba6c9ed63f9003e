"""auvgraph.viz: seeing the results.

- :mod:`auvgraph.viz.recording`: ``write_recording(path, mission, results)``, the
  Rerun recording (.rrd) of a mission and its solutions on the ``mission_time``
  timeline (NED world, tracks, vehicle pose, 1-σ/2-σ ellipsoids, current profile,
  velocity and diagnostic series).
- :mod:`auvgraph.viz.blueprint`: ``default_blueprint(labels)``, the viewer layout.
- :mod:`auvgraph.viz.view`: ``run_view(args)`` for ``auvgraph view`` (native viewer,
  or the web viewer on 127.0.0.1), ``build_view_command``.
- :mod:`auvgraph.viz.plots`: ``thesis_figures(rows, out_dir, missions)``, PNG
  figures after thesis Figures 5.4, 5.6, 5.7 and 5.8.
- :mod:`auvgraph.viz.geojson`: ``track_geojson(result, origin)``,
  ``write_geojson(path, mission, results)``.

The submodules are not imported here: Rerun and matplotlib load only when used.
"""
