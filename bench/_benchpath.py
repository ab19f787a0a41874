"""Imported first by every bench script: `python bench/X.py` puts bench/ at sys.path[0], where
bench/codegen.py would shadow the `codegen` package; put the checkout's root there instead."""

import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]
sys.path.insert(0, os.path.dirname(_here))
