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
    VolskinError,
    WriteError,
)
from .formats import ReadOptions, read_scene
from .stitch import stitch

__version__ = "0.1.0"

__all__ = [
    "BakeOptions", "ConfigError", "InputError", "InputMissingError", "OutputError",
    "ReadOptions", "RigError", "Settings", "UnsupportedError", "VolskinError", "WriteError",
    "bake", "load_settings", "prepare", "read_scene", "stitch",
]
