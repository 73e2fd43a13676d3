"""Shared pieces of the benchmarks and tests: small simulators independent of the physics world."""
