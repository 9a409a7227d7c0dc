"""tetherlab: a testbed for cooperative transport of a tethered payload by several multi-rotor UAVs.

The model follows "Analysis, planning and control for cooperative transportation of tethered
multi-rotor UAVs" (equation numbers in docstrings are that paper's).
"""

__version__ = "0.1.0"
