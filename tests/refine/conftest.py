"""The refine tests share the fit tests' scene builders (tests/fit/scenes.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fit"))
