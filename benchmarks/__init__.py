"""Issue 6: throughput benchmark of the engine against NumPy, Numba, diffrax and SciPy baselines.

``python -m benchmarks.throughput [--quick] [--sizes 1,100,10000,100000]`` (see RESULTS.md).
"""
