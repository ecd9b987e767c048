"""Execution of experiments: headless runs, their metrics, and regression checks of recordings."""
