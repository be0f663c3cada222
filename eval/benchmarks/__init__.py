"""Benchmarks: each prints its rates beside a reference measured in the same run."""
