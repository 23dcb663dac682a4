"""Tailright onboard."""
