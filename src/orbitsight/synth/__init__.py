"""Synthetic orbital stereo recordings with exact ground truth."""

from orbitsight.synth.generate import GenerateOptions, generate, generate_recording

__all__ = ["GenerateOptions", "generate", "generate_recording"]
