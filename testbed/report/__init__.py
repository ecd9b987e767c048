"""The paper's validation reproduced: the report's numbers (``report``), its markdown (``markdown``), its figures
(``figures``), the paper's printed numbers (``paper``), and PNGs of any recording (``plot``)."""
