"""Compare two USD stages attribute by attribute, time sample by time sample."""

from __future__ import annotations

import numpy as np
from pxr import Usd

BAKED_ATTRIBUTES = ("points", "normals", "extent", "xformOp:transform", "extentsHint")


def baked_values(stage: Usd.Stage, prim_path: str, name: str) -> dict[float, np.ndarray]:
    attr = stage.GetPrimAtPath(prim_path).GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return {}
    times = attr.GetTimeSamples()
    if not times:
        return {float("nan"): np.array(attr.Get(), dtype=np.float64)}
    return {t: np.array(attr.Get(t), dtype=np.float64) for t in times}


def compare_stages(ours: Usd.Stage, reference: Usd.Stage, *, atol: float = 0.0,
                   bitwise: tuple[str, ...] = ()) -> int:
    """Assert every baked attribute of ``reference`` is in ``ours`` with the same samples.

    Returns how many (prim, attribute, time) samples were compared, so a test can make sure
    it compared something. ``bitwise`` attributes must match to the last bit (as float32).
    """
    compared = 0
    for prim in reference.Traverse():
        for name in BAKED_ATTRIBUTES:
            expected = baked_values(reference, str(prim.GetPath()), name)
            if not expected:
                continue
            actual = baked_values(ours, str(prim.GetPath()), name)
            where = f"{prim.GetPath()}.{name}"
            assert list(actual) == list(expected) or (
                len(actual) == len(expected) == 1 and np.isnan(list(actual)[0])
                and np.isnan(list(expected)[0])), f"{where}: times differ"
            for (time, want), got in zip(expected.items(), actual.values()):
                assert got.shape == want.shape, f"{where} @ {time}: shape"
                np.testing.assert_allclose(got, want, rtol=0, atol=atol,
                                           err_msg=f"{where} @ {time}")
                if name in bitwise:
                    assert np.array_equal(got.astype(np.float32).view(np.uint32),
                                          want.astype(np.float32).view(np.uint32)), \
                        f"{where} @ {time}: not bit-identical"
                compared += 1
    return compared
