"""Infrastructure under every layer: argument checks, machine limits, progress and warnings.

``validation`` checks the Python API's arguments, ``argtypes`` the value domains the
planners hold (int32 counts, 32-bit seeds, float32 noise), ``limits`` sizes a run against
the machine before it starts, ``progress`` makes every progress bar, ``diagnostics``
silences and counts what the engines underneath print, and ``trees`` batches array trees.
"""
