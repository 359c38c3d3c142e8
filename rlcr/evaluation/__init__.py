"""Evaluation suites: many scenarios, crash-isolated workers, resumable results, reports."""

# Kept here, away from the pipeline's imports, so the command line can list them without loading the solvers.
BACKENDS = ("local", "ray")
BUILTIN_SUITES = ("paper", "random-100", "random-1000", "compare-paper")
