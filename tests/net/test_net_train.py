"""Training (PyTorch): the loss falls, a run is deterministic and resumes exactly,
and ONNX Runtime agrees with PyTorch on the exported graph."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from orbitsight.net.config import DecodeConfig, NetConfig  # noqa: E402
from orbitsight.net.data import CachedFrames, build_cache, make_sample, network_input  # noqa: E402
from orbitsight.net.decode import OUTPUT_NAMES  # noqa: E402
from orbitsight.net.loss import collate, yolact_kp_loss  # noqa: E402
from orbitsight.net.model import YolactKP  # noqa: E402
from orbitsight.net.runtime import DEFAULT_MODEL  # noqa: E402
from orbitsight.net.train import TrainConfig, train  # noqa: E402

NET = NetConfig()


def test_loss_falls_on_a_fixed_batch(tiny_recording, tmp_path):
    frames = CachedFrames(build_cache([tiny_recording], tmp_path / "cache", NET, progress=False))
    batch = collate([make_sample(frames, i, NET, None, 0, 0) for i in range(len(frames))])
    assert batch["image"].shape == (3, 3, 256, 320)
    assert any(len(b) for b in batch["boxes"])
    torch.manual_seed(0)
    model = YolactKP(NET)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(12):
        loss, terms = yolact_kp_loss(model(batch["image"], with_semantic=True), batch, NET)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
        assert all(np.isfinite(v) for v in terms.values())
    assert losses[-1] < 0.7 * losses[0], losses


def _state(path):
    return torch.load(path, weights_only=False)["model"]


def _cfg(rec, out, steps):
    return TrainConfig(data=[str(rec)], out=str(out), epochs=2, batch=2, workers=0,
                       warmup_steps=1, max_steps=steps, seed=5)


@pytest.fixture(scope="module")
def two_steps(tiny_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("run2")
    return train(_cfg(tiny_recording, out, 2), progress=False)


def test_same_seed_same_weights_and_resume_is_exact(tiny_recording, two_steps, tmp_path):
    again = train(_cfg(tiny_recording, tmp_path / "a", 2), progress=False)
    resumed_dir = tmp_path / "b"
    train(_cfg(tiny_recording, resumed_dir, 1), progress=False)
    resumed = train(_cfg(tiny_recording, resumed_dir, 2), progress=False)
    ref = _state(two_steps)
    for other in (_state(again), _state(resumed)):
        for k, v in ref.items():
            torch.testing.assert_close(other[k], v, rtol=0, atol=0, msg=k)


@pytest.fixture(scope="module")
def exported(two_steps, tmp_path_factory):
    from orbitsight.net.export import export_onnx

    return export_onnx(two_steps, tmp_path_factory.mktemp("onnx") / "m.onnx")


def test_onnx_runtime_agrees_with_pytorch(tiny_recording, two_steps, exported):
    from orbitsight.io.recording import Recording
    from orbitsight.net.export import load_checkpoint
    from orbitsight.net.runtime import NetworkDetector, TorchDetector

    module, net, _ = load_checkpoint(two_steps)
    dcfg = DecodeConfig(score_threshold=0.005)
    ort_det = NetworkDetector(exported, dcfg)
    pt_det = TorchDetector(module, net, dcfg)
    image = Recording(tiny_recording).left(1)
    x = network_input(image, net)
    a, b = ort_det.forward(x), pt_det.forward(x)
    for name in OUTPUT_NAMES:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-3, atol=1e-4, err_msg=name)
    # (decoded detections are compared on the shipped, trained model below: an
    # untrained model's mask logits sit at 0, where rounding flips pixels)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file() or not DEFAULT_MODEL.with_suffix(".pt").is_file(),
                    reason="no shipped model")
def test_shipped_onnx_and_pytorch_weights_give_the_same_detections(tiny_recording):
    from orbitsight.io.recording import Recording
    from orbitsight.net.export import load_checkpoint
    from orbitsight.net.runtime import NetworkDetector, TorchDetector

    module, net, _ = load_checkpoint(DEFAULT_MODEL.with_suffix(".pt"))
    ort_det, pt_det = NetworkDetector(), TorchDetector(module, net)
    n = 0
    for f in range(3):
        image = Recording(tiny_recording).left(f)
        x = network_input(image, net)
        a, b = ort_det.forward(x), pt_det.forward(x)
        for name in OUTPUT_NAMES:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-3, atol=2e-4, err_msg=name)
        da, db = ort_det.raw(image), pt_det.raw(image)
        assert len(da) == len(db)
        n += len(da)
        for p, q in zip(da, db, strict=True):
            assert p.category_id == q.category_id and abs(p.score - q.score) < 1e-4
            assert (p.mask & q.mask).sum() / max((p.mask | q.mask).sum(), 1) > 0.99
            np.testing.assert_allclose(p.keypoints[:, :2], q.keypoints[:, :2], atol=0.05)
    assert n > 0


def test_int8_model_keeps_metadata_and_runs(tiny_recording, exported, tmp_path):
    from orbitsight.io.recording import Recording
    from orbitsight.net.export import quantize_int8
    from orbitsight.net.runtime import NetworkDetector

    q = quantize_int8(exported, tmp_path / "m_int8.onnx", [tiny_recording], frames=2)
    det = NetworkDetector(q, DecodeConfig(score_threshold=0.02))
    out = det.forward(network_input(Recording(tiny_recording).left(0), det.net))
    assert set(out) == set(OUTPUT_NAMES)
    assert all(np.isfinite(v).all() for v in out.values())
