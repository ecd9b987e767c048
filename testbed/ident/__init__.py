"""Identification: output-error models of the delayed loop from device samples, and their realizations."""
