"""Benchmarks that print figures and write JSON: ``youbot-hil bench driver|control``."""
