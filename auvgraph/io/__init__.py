"""auvgraph.io"""
