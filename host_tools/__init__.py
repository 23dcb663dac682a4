"""Tailright host_tools."""
