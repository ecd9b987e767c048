"""Input and output: the trace type (every recorded series), every Rerun call (recordings), provenance, hashes and
atomic writes."""
