"""The preprocessing stages, each a transform on DRPoints, and their compiled kernels."""
