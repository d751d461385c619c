"""Benchmarks behind `torchpwlfd bench` and `torchpwlfd table1`: they measure, tests assert."""
