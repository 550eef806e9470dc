"""Speed and sample-efficiency benchmarks that print comparable figures."""
