"""Design files: TOML in, a checked ``Design`` out."""

from toolbox.design.load import load_design
from toolbox.design.schema import Design

__all__ = ["Design", "load_design"]
