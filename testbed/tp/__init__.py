"""The extended TP model transformation: HOSVD, convex hulls, the TP model and its file format."""
