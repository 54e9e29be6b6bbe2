"""The experiments behind docs/results.md, run as modules from the repository root
(``python -m experiments.cmdp_suite``, ...). Not installed with the package."""
