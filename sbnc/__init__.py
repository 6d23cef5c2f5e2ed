"""sbnc: sampling-based predictive control with search-based noise control."""

__version__ = "0.1.0"
