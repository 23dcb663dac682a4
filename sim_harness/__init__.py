"""Tailright sim_harness."""
