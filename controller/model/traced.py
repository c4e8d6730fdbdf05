"""Small inference graphs recorded once with torch.jit.trace (frozen) and replayed: at batch 1 most of a call's time
is per-op dispatch in Python, which the replay skips. A trace is used only if it gives the Python path's result to
the bit on the inputs it was made from; otherwise, or when tracing fails, the Python path serves."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable

import torch
from torch import nn

log = logging.getLogger(__name__)

MAX_TRACES = 8  # shapes traced per graph (the app runs batch 1; an evaluation a few); more run the Python path


class _AsModule(nn.Module):
    def __init__(self, fn: Callable[..., torch.Tensor]) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        return self.fn(*args)


class TracedCall:
    """fn(*tensors) -> tensor, replayed from a trace per input shape and dtype when gradients are off."""

    def __init__(self, fn: Callable[..., torch.Tensor], name: str) -> None:
        self.fn = fn
        self.name = name
        self._calls: dict[tuple, Callable[..., torch.Tensor]] = {}

    def __call__(self, *args: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled():
            return self.fn(*args)  # a trace records no backward
        key = tuple((a.shape, a.dtype) for a in args)
        call = self._calls.get(key)
        if call is None:
            call = self._trace(key, args)
        return call(*args)

    def made(self) -> dict[tuple, bool]:
        """Each input signature seen so far -> whether a trace serves it (False: the Python path does)."""
        return {key: call is not self.fn for key, call in self._calls.items()}

    def _trace(self, key: tuple, args: tuple[torch.Tensor, ...]) -> Callable[..., torch.Tensor]:
        if len(self._calls) >= MAX_TRACES:
            return self.fn
        module = None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # TracerWarnings on Python loops: they unroll, as intended
                module = torch.jit.freeze(torch.jit.trace(_AsModule(self.fn), args, check_trace=False).eval())
                same = torch.equal(module(*args), self.fn(*args))
        except Exception as e:  # noqa: BLE001 - any failure to trace leaves the Python path, which works
            # e.g. int8's prepacked layers, which torch.jit.trace cannot record
            log.info("%s: no trace for batch %d (%s); the Python path serves it", self.name, len(args[0]),
                     str(e).splitlines()[0][:160])
            same = False
        if module is not None and not same:
            log.warning("%s: the trace for batch %d differs from the Python path; not used", self.name, len(args[0]))
        call = module if same else self.fn
        self._calls[key] = call
        return call
