"""The paper's validation reproduced: the report, its figures, and the paper's printed numbers."""
