"""Synthetic orbital stereo recordings with exact ground truth.

``orbitsight.synth.generate.generate`` makes recordings; ``synth.scene`` and
``synth.render`` draw and ray-cast the scenes.
"""

from orbitsight.synth.generate import GenerateOptions, generate_recording

__all__ = ["GenerateOptions", "generate_recording"]
