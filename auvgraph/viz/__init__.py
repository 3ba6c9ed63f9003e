"""auvgraph.viz"""
