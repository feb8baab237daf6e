"""Benchmarks behind ``vlp bench …``: baseline and ours on the same inputs, a table and a JSON file each."""
