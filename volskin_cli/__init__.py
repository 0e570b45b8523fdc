"""volskin: constant-volume skinning for USD and glTF point caches."""

__version__ = "0.1.0"
