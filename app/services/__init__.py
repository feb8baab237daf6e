"""Use cases: load and store through persistence, call algorithms, own the transactions."""
