"""Alias of :mod:`sb3_cpl.data.generate.cache` (the module moved there); kept so old imports work."""

from sb3_cpl.data.generate.cache import (
    CACHE_ENV,
    IMAGE_TINY,
    NAMED_DATASETS,
    cache_dir,
    cached_path,
    config_for,
    get_or_create,
    resolve_params,
)

__all__ = [
    "CACHE_ENV",
    "IMAGE_TINY",
    "NAMED_DATASETS",
    "cache_dir",
    "cached_path",
    "config_for",
    "get_or_create",
    "resolve_params",
]
