"""Physics: the plant and its delayed loop, delay profiles, operator inputs, and the MuJoCo device loop."""
