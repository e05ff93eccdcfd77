#!/usr/bin/env python3
"""Synthetic SemanticKITTI street sequences: python tools/synth/generate.py --out DIR ..."""
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")  # single core: numpy BLAS threads off
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from synth.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
