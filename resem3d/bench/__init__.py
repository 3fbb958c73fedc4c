"""Benchmarks: each module has main(argv) and prints a table plus JSON."""
