"""Helpers shared by tests: plain functions and types, imported by tests and conftest files alike."""
