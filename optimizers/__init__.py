"""Evolutionary strategies and first-order baselines over flat parameter vectors."""
