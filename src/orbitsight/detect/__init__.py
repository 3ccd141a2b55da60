"""Stage 2: detectors that turn a left image into Detections (oracle; the network later)."""

from orbitsight.detect.oracle import DEGRADED, OracleConfig, OracleDetector

__all__ = ["DEGRADED", "OracleConfig", "OracleDetector"]
