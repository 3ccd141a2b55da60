import pytest

from orbitsight.synth.generate import GenerateOptions, generate


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory):
    """Three generated frames (seed 77), never used for the shipped model."""
    root = tmp_path_factory.mktemp("netrec")
    return generate(root / "rec", GenerateOptions(frames=3, seed=77, progress=False))[0]
