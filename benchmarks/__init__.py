"""Benchmarks of auvgraph: `make bench` (python -m benchmarks) runs them all."""
