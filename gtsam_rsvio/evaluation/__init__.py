"""Evaluation: APE through evo, the paper's tables, plots."""
