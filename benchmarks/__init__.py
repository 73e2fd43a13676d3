"""Benchmark scripts: run as modules from the project root, e.g. ``python -m benchmarks.bench_planning``."""
