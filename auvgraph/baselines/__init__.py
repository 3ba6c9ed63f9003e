"""auvgraph.baselines"""
