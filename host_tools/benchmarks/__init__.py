"""Benchmark modules for `make bench`: one per area, each with run() -> list[Figure]."""
