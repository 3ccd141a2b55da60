"""orbitsight: perception for space manipulators.

Stereo video in, a world-frame map of replacing models and obstacles out
(after Koshelev et al., 2022).  The public API is re-exported here.
"""

__version__ = "0.1.0"
