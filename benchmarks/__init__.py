"""Benchmarks (`make bench`): each writes benchmarks/results/<name>.json."""
