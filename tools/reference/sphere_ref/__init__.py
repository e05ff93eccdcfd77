"""PyTorch reference of SPHERE (see ../../shared/SPEC.md, sections 2-5).

This package is a tool: the Rust engine never imports it. It exists to produce golden
fixtures that the engine is checked against stage by stage, and later to train.
"""
from .config import Config, load_config  # noqa: F401
from .model import SPHERE  # noqa: F401
