"""The search over noise levels, as pure functions on an array tree (mctx-style).

``tree`` holds the fixed-capacity tree and its select / expand / backup operations,
``selection`` the pluggable selection rules and value transforms, and ``step`` one
search transition, with optional rollouts, that a planner calls from its update.
"""
