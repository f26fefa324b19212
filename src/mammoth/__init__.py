"""MAMMOTH: multi-modal off-road navigation policies."""
__version__ = "0.1.0"
