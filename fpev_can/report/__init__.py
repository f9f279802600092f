"""Plots and summaries (matplotlib, Agg backend: no display needed)."""
