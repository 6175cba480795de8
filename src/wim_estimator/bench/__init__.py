"""Benchmarks that print measured figures (`wim-bench`)."""
