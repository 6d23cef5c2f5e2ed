"""Experiments of the paper: Table I / Fig. 3 / Fig. 4."""
