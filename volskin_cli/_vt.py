"""Frames in ``Vt.Vec3fArray`` storage, seen from numpy: a baked frame lives in one VtArray
from the native kernel to the file, so it is neither held twice nor copied on its way out.

The skinning writes a frame into a VtArray (:func:`in_vtarray`, or in place into the one the
kernel skinned into) and the bake keeps a read-only numpy view of it; the USD writer finds the
VtArray behind that view (:func:`vtarray_of`) and authors it as it is.
"""

from __future__ import annotations

import ctypes

import numpy as np
from pxr import Vt


def vtarray_of(values: np.ndarray) -> Vt.Vec3fArray | None:
    """The ``Vt.Vec3fArray`` whose whole storage ``values`` is (``np.asarray`` of it), or None."""
    base = values.base
    owner = base.obj if isinstance(base, memoryview) else None
    if (isinstance(owner, Vt.Vec3fArray) and values.dtype == np.float32
            and values.shape == (len(owner), 3)):
        return owner
    return None


def writable(kept: np.ndarray) -> np.ndarray:
    """A writable alias of a VtArray's storage, which numpy sees as read-only. Writing it is
    safe only while that VtArray shares its storage with no other (a new one, or the one the
    kernel just skinned into); the alias does not keep it alive, so use it at once."""
    if not len(kept):
        return np.empty((0, 3), np.float32)
    storage = (ctypes.c_float * kept.size).from_address(kept.ctypes.data)
    return np.ctypeslib.as_array(storage).reshape(kept.shape)


def in_vtarray(values: np.ndarray) -> np.ndarray:
    """(N, 3) ``values`` as float32 in a new ``Vt.Vec3fArray``, seen read-only, bit for bit
    (one copy; ``Vt.Vec3fArray.FromNumpy`` converts float by float, four times slower)."""
    kept = np.asarray(Vt.Vec3fArray(len(values)))
    writable(kept)[...] = values
    return kept
