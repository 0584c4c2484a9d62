"""Development tooling: benchmarks, the synthetic recording generator, detector training.

No runtime module imports this package; its command line is `python -m tracker.bench`."""
