"""Benchmark tooling: metrics over seeds, summaries of run directories, comparison figures."""
