"""The benchmark suite: one `bench_<area>.py` per part, results in `benchmarks/results/`."""
