"""The benchmarks, run as modules from the repository root (``python -m bench.throughput``,
``python -m bench.compare``, ...; bench/README.md lists them). Not installed with the package."""
