"""Headless scenarios: each runs the simulated robot and writes DIR/summary.json."""
