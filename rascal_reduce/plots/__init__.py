"""Plots (matplotlib, Agg backend, PNG at 150 dpi, one consistent style, units on every axis).

Each plot function takes arrays or named results and a path, draws one figure and writes
it atomically. The numerics never import this package.
"""
