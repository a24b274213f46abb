"""Puts tests/ on sys.path, so that the shared helpers import as ``from gloo import run_group``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
