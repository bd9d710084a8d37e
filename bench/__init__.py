"""Benchmarks: each `bench/<topic>.py` prints tables of Fortezza's figures side by side
with a baseline measured in the same run, and writes them to docs/bench/<topic>.md.

Run one with `python -m bench.<topic>`, all with `make bench` (`python -m bench`).
"""
