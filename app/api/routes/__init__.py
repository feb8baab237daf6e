"""Thin route handlers: parse, authorise, call a service, return a schema."""
