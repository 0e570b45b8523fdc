"""volskin: constant-volume skinning for USD and glTF point caches.

The command line (``volskin``) is a thin layer over these functions.
"""

from .bake import BakeOptions, bake, prepare
from .config import Settings, load_settings
from .errors import (
    ConfigError,
    InputError,
    InputMissingError,
    OutputError,
    RigError,
    UnsupportedError,
    UsageError,
    VolskinError,
    WriteError,
)
from .formats import ReadOptions, read_scene
from .frames import FrameSpecError, parse_frames

__version__ = "0.1.0"

__all__ = [
    "BakeOptions", "ConfigError", "FrameSpecError", "InputError", "InputMissingError",
    "OutputError", "ReadOptions", "RigError", "Settings", "UnsupportedError", "UsageError",
    "VolskinError", "WriteError", "bake", "load_settings", "parse_frames", "prepare",
    "read_scene",
]
