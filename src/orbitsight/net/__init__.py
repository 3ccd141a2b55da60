"""Stage 2: the YOLACT-style network with its keypoints-mask branch (docs/network.md).

The run-time path (ONNX Runtime + NumPy) imports without PyTorch::

    NetworkDetector      detector(frame, image) -> [Detection], ONNX Runtime
    NetConfig, DecodeConfig   the network's geometry and its post-processing
    decode               the one post-processor of the PyTorch and ONNX Runtime paths

Training and export (``model``, ``loss``, ``train``, ``export``) need the
``train`` extra.
"""

from orbitsight.net.config import DecodeConfig, NetConfig
from orbitsight.net.decode import decode
from orbitsight.net.runtime import DEFAULT_MODEL, ModelError, NetworkDetector

__all__ = ["DEFAULT_MODEL", "DecodeConfig", "ModelError", "NetConfig", "NetworkDetector", "decode"]
