"""Numpy array fields for the wire models.

`array_field(dtype, ndim, ...)` returns an annotated type that pydantic validates: it accepts an
ndarray or nested lists, casts to the declared dtype, checks the number of dimensions, a size cap and
(for floats) finiteness, and stores a read-only copy so a frozen model stays frozen.

On the wire (see `schemas.codec`) an array is the msgpack map
``{"__ndarray__": true, "dtype": "<f8", "shape": [rows, cols], "data": <raw little-endian bytes>}``,
readable from any language. In JSON Schema it appears as nested number arrays.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, WithJsonSchema

#: Default cap on the number of elements of one array field (a 10,000-step trajectory of 3-D states
#: is 30,000 elements). Larger payloads are refused by validation, not silently truncated.
DEFAULT_MAX_ELEMENTS = 1_000_000

_ALLOWED_DTYPES = {"float64", "float32", "int64", "int32", "int8", "uint8", "bool"}


def _validator(dtype: str, ndim: int | None, max_elements: int, allow_nonfinite: bool):
    def validate(value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            if value.dtype.kind not in "biuf":
                raise ValueError(f"array of dtype {value.dtype} is not numeric")
            if value.dtype.kind == "f" and np.dtype(dtype).kind in "iub":
                raise ValueError(f"expected an integer array ({dtype}), got {value.dtype}")
            arr = value
        else:
            if isinstance(value, str | bytes | dict):
                raise ValueError(f"expected an array or nested list, got {type(value).__name__}")
            try:
                arr = np.asarray(value)
            except (ValueError, TypeError) as exc:
                raise ValueError(f"not a rectangular numeric array: {exc}") from exc
            if arr.dtype.kind not in "biuf" and arr.size:
                raise ValueError(f"array elements must be numbers, got dtype {arr.dtype}")
            integral = not arr.size or bool(np.all(np.isfinite(arr) & (arr == np.round(arr))))
            if arr.dtype.kind == "f" and np.dtype(dtype).kind in "iub" and not integral:
                raise ValueError(f"expected integers ({dtype})")
        if arr.size > max_elements:
            raise ValueError(f"array has {arr.size} elements, more than the limit {max_elements}")
        if ndim is not None and arr.ndim != ndim and not (arr.size == 0 and ndim >= 1):
            raise ValueError(f"expected {ndim}-D array, got shape {arr.shape}")
        if arr.size == 0 and ndim is not None and arr.ndim != ndim:
            arr = arr.reshape((0,) * ndim)
        out = np.array(arr, dtype=dtype, copy=True)
        if out.dtype.kind == "f" and not allow_nonfinite and not np.all(np.isfinite(out)):
            raise ValueError("array contains NaN or infinity")
        out.setflags(write=False)
        return out

    return validate


def array_field(
    dtype: str = "float64",
    ndim: int | None = None,
    *,
    max_elements: int = DEFAULT_MAX_ELEMENTS,
    allow_nonfinite: bool = False,
):
    """An ndarray-valued pydantic field type of fixed dtype and number of dimensions."""
    if dtype not in _ALLOWED_DTYPES:
        raise ValueError(f"unsupported dtype {dtype!r}")
    item = {"type": "integer"} if np.dtype(dtype).kind in "iu" else {"type": "number"}
    if dtype == "bool":
        item = {"type": "boolean"}
    schema: dict[str, Any] = item
    for _ in range(ndim or 1):
        schema = {"type": "array", "items": schema}
    schema = {**schema, "description": f"{dtype} array, {ndim}-D; msgpack: {{__ndarray__, dtype, shape, data}}"}
    return Annotated[
        np.ndarray,
        PlainValidator(_validator(dtype, ndim, max_elements, allow_nonfinite)),
        PlainSerializer(lambda a: a.tolist(), when_used="json"),
        WithJsonSchema(schema),
    ]


def values_equal(a: Any, b: Any) -> bool:
    """Structural equality that treats ndarrays by shape, dtype and values (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(values_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(values_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b
