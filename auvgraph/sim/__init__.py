"""auvgraph.sim"""
