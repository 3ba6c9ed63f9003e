"""auvgraph.model"""
