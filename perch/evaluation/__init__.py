"""Evaluation: the paper's experiments, Monte Carlo campaigns and the benchmarks.

- :mod:`perch.evaluation.experiments`: sections 5.2 to 5.4 of the paper
  regenerated with ground truth (figures and tables in a folder).
- :mod:`perch.evaluation.campaign`: many randomized simulator runs in
  parallel, with success rate, confidence interval and percentiles.
- :mod:`perch.evaluation.bench`: estimator and simulator benchmarks.

Submodules are imported on use (they pull in OpenCV, SciPy and matplotlib).
"""
