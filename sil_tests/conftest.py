"""SIL suite configuration: the helpers live in silcommon.py (same folder, on sys.path)."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
