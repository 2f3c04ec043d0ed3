"""drumflow: the stochastic minimal model of granular surface flow in rotating drums.

Importing the package imports no numba: kernels load only where a study runs.
"""
__version__ = "0.1.0"
