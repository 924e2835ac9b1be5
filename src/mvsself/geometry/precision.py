"""Geometry in full precision, whatever the caller's precision settings.

Pixel coordinates need more bits than a network's activations: bfloat16 keeps 8 significant bits,
so a coordinate between 1024 and 2047 px is rounded to a multiple of 8 px, and TF32 (10 bits)
puts one near 1600 px about 0.5 px off. Two process-wide settings would lower the precision of the
geometry's matrix products behind its back: an enclosing ``torch.autocast`` (Lightning's
``trainer.precision=bf16-mixed`` / ``16-mixed`` runs the whole training step under one) and the
float32 matmul precision (``torch.set_float32_matmul_precision("high")`` lets CUDA use TF32, and
oneDNN bfloat16 on CPUs with bf16 units). :func:`full_precision` turns both off for the functions of
:mod:`mvsself.geometry` that it decorates, and computes in at least float32: float32 and float64
inputs are used as they are (so results in float32 do not change by a bit), float16 and bfloat16
ones are promoted to float32 and the results are float32.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch
from torch import Tensor

__all__ = ["full_precision", "full_precision_context"]

F = TypeVar("F", bound=Callable)


@contextlib.contextmanager
def full_precision_context(device_type: str) -> Iterator[None]:
    """Inside: no autocast on ``device_type`` and float32 matrix products in full float32 (IEEE, no TF32 or
    bfloat16 inside them) on CUDA and on the CPU's oneDNN."""
    autocast = (
        torch.autocast(device_type=device_type, enabled=False)
        if device_type in _AUTOCAST_DEVICES
        else contextlib.nullcontext()
    )
    with autocast, _ieee_matmul():
        yield


_AUTOCAST_DEVICES = ("cpu", "cuda", "xpu", "mps", "hpu")


def _matmul_backends() -> list:
    """The per-backend float32 matmul precision settings of torch >= 2.9 (``fp32_precision``); [] before."""
    backends = [torch.backends.cuda.matmul, getattr(torch.backends.mkldnn, "matmul", None)]
    return [b for b in backends if b is not None and hasattr(b, "fp32_precision")]


@contextlib.contextmanager
def _ieee_matmul() -> Iterator[None]:
    # torch >= 2.9 refuses to read the legacy setting once the new per-backend one was used (and reads the
    # new one in either case): save and restore the new one where it exists, the legacy one elsewhere.
    backends = _matmul_backends()
    if not backends:
        previous = torch.get_float32_matmul_precision()
        if previous == "highest":
            yield
            return
        torch.set_float32_matmul_precision("highest")
        try:
            yield
        finally:
            torch.set_float32_matmul_precision(previous)
        return
    inherited = getattr(torch.backends, "fp32_precision", "none")  # what "none" on a backend means
    changed = [(b, b.fp32_precision) for b in backends if (b.fp32_precision, inherited) not in _IEEE]
    for backend, _ in changed:
        backend.fp32_precision = "ieee"
    try:
        yield
    finally:
        for backend, value in changed:
            backend.fp32_precision = value


# (a backend's setting, the global one) pairs that mean plain float32 products
_IEEE = {("ieee", g) for g in ("none", "ieee", "tf32", "bf16")} | {("none", "none"), ("none", "ieee")}


def _promote(value):
    if isinstance(value, Tensor) and value.is_floating_point() and value.element_size() < 4:
        return value.float()
    return value


def full_precision(fn: F) -> F:
    """Run ``fn`` under :func:`full_precision_context` for the device of its first tensor argument, with
    float16 / bfloat16 tensor arguments promoted to float32."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        device = next((a.device for a in (*args, *kwargs.values()) if isinstance(a, Tensor)), None)
        if device is None:
            return fn(*args, **kwargs)
        args = tuple(_promote(a) for a in args)
        kwargs = {k: _promote(v) for k, v in kwargs.items()}
        with full_precision_context(device.type):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
