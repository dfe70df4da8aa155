"""Benchmarks (`sarl bench ...`). Not tests: they measure, print and never fail on a figure."""
