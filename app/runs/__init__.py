"""Runs: their states, orchestration and results."""
