"""Root conftest: makes the project root importable (``benchmarks.support`` for test simulators)."""
