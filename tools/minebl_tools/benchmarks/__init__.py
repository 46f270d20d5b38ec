"""Benchmarks that write their numbers and plots (PNG, matplotlib's Agg backend) to a folder.

- :mod:`minebl_tools.benchmarks.solvers`: the MineBL paper's Sec. 4.1 simulations (Figures 8 to 10)
  for every multilateration method beside the Cramer-Rao bound, and microseconds per solve.
"""
