"""Python's cyclic garbage collector paused while a sweep's bookkeeping makes a million small objects.

Each object allocated counts towards the next collection, and each collection walks every object
alive: planning 1e6 cells spent 0.7 us a cell in collections that found nothing to free (the cells,
keys and results hold no reference cycles). Reference counting still frees everything as usual.
"""
from __future__ import annotations

import gc
from contextlib import contextmanager


@contextmanager
def paused():
    """The collector off inside the block (as it was before, after it); nesting is safe."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
