"""Acceptance limits, pass/fail records and reports built on the analyses."""
