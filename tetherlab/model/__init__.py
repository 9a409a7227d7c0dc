"""The tethered system as math: no I/O, numpy/scipy only.

Frame: the paper's F0, x and y horizontal, z up, so gravity is [0, 0, -9.81] m/s².
"""
