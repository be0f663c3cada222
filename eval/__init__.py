"""Evaluation: episodes on shared seeds, comparisons with confidence intervals, failure analyses, the
paper's reproductions and the benchmarks (`python -m eval`)."""
