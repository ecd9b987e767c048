"""Input and output: every Rerun call (recordings), provenance, hashes and atomic writes."""
