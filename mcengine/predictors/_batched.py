"""Batched matrix products that round the same whatever the batch size.

Under MKL's conditional numerical reproducibility (:mod:`mcengine._reproducible`) a batched
GEMM gives each matrix the bits it gets alone in a batch of two or more, on any thread count:
MKL hands whole matrices to threads. A batch of one is another call (one GEMM, which MKL splits
across threads along its inner dimension), so it rounds differently — and a realisation alone in
its chunk would differ from the same realisation among others. These compute a lone matrix as
the first of two. Use them wherever the batch is the chunk's realisations (or a multiple that
can be one); a batch of R·S points can never be one.
"""
from __future__ import annotations

from .._torch import torch

__all__ = ["bmm", "matmul"]


def bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.bmm(a, b)``; a (B, m, k), b (B, k, n) -> (B, m, n), the same bits for any B."""
    if a.shape[0] == 1:
        return torch.bmm(a.expand(2, -1, -1), b.expand(2, -1, -1))[:1]
    return torch.bmm(a, b)


def matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` over matching leading dimensions; a (..., m, k), b (..., k, n) -> (..., m, n),
    the same bits whatever the leading dimensions' sizes."""
    lead = a.shape[:-2]
    out = bmm(a.reshape(-1, *a.shape[-2:]), b.reshape(-1, *b.shape[-2:]))
    return out.reshape(*lead, *out.shape[-2:])
