"""What the library writes: result files, output checks, provenance and figures.

``files`` is the one atomic writer and strict JSON encoder, ``outputs`` checks and locks
output paths before a run, ``provenance`` records where a result came from, and
``plotting`` draws the shared cost-to-go figures.
"""
