"""Small generated recordings shared by the stereo tests (made once per session)."""

from __future__ import annotations

import pytest

from orbitsight.synth.generate import GenerateOptions, generate

#: Seeds of the accuracy recordings. The StereoConfig defaults were tuned on
#: seeds 1-6 (docs/stereo.md); these are scenes the tuning did not see.
EVAL_SEEDS = (11, 12, 13)


def _make(root, seed: int, frames: int, distortion: bool):
    return generate(root, GenerateOptions(
        frames=frames, seed=seed, image_size=(640, 480), progress=False,
        distortion=distortion))[0]


@pytest.fixture(scope="session")
def eval_recordings(tmp_path_factory):
    base = tmp_path_factory.mktemp("stereo_eval")
    return [_make(base / f"s{s}", s, 1, False) for s in EVAL_SEEDS]


@pytest.fixture(scope="session")
def sky_recording(tmp_path_factory):
    """A scene with a large patch of black sky (seed 1: the top band of frame 0)."""
    return _make(tmp_path_factory.mktemp("stereo_sky") / "rec", 1, 1, False)


@pytest.fixture(scope="session")
def distorted_recording(tmp_path_factory):
    return _make(tmp_path_factory.mktemp("stereo_dist") / "rec", 21, 2, True)
