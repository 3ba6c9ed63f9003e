"""auvgraph.graph"""
