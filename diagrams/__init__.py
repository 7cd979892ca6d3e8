"""Scenario, latency-table, logger-parameter and policy-config YAML, installed as lapdrake.diagrams."""
