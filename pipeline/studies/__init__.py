"""Study drivers: each turns a validated Spec into a labelled dataset, using one model and one set of kernels.

A driver module defines NUMERICS_VERSION (bumped when its numbers would change) and
build(spec, executor) -> xarray.Dataset.
"""
import importlib


def driver(study: str):
    return importlib.import_module(f"{__name__}.{study}")
