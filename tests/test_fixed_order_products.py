"""The compiled fixed-order float32 products (``mce_gemm``, ``mce_gemm_complex``) and the
spectral screens' frames made with them.

The products are defined by their arithmetic: every entry the sum over the inner index in
order, the first product its start, each product rounded before its add. The reference below
is that definition written with torch's elementwise float32 operations (each one correctly
rounded), so equality is bit for bit, on any CPU. The screens' frames from them must then be
the BLAS path's frames to float32 rounding, and a realisation's frames must not depend on the
realisations beside it or on the threads (the products share out rows or realisations).
"""
import pytest
import torch

from mcengine.predictors import ckernel, framekernels
from mcengine.turbulence import spectral
from mcengine.turbulence.spectral import SpectralScreens

pytestmark = pytest.mark.skipif(ckernel._compiler() is None, reason="no C compiler")


def _definition(A, B):
    E = B.shape[0]
    A = A.expand(E, -1, -1)
    acc = A[:, :, 0, None] * B[:, None, 0, :]
    for p in range(1, A.shape[2]):
        acc = acc + A[:, :, p, None] * B[:, None, p, :]
    return acc


def _written_out(Z):
    """[[Re Z, −Im Z], [Im Z, Re Z]]."""
    return torch.cat([torch.cat([Z.real, -Z.imag], 2), torch.cat([Z.imag, Z.real], 2)], 1)


# 4-row blocks and their remainders, 32- and 16-column blocks and 1..15 leftover columns
SHAPES = [(3, 7, 5, 37), (2, 266, 266, 74), (2, 74, 266, 1184), (1, 1, 1, 1), (2, 9, 33, 17),
          (1, 6, 4, 15), (3, 5, 2, 48)]


@pytest.mark.parametrize("E,M,P,N", SHAPES)
@pytest.mark.parametrize("shared", [False, True])
def test_gemm_is_its_definition_bit_for_bit(E, M, P, N, shared):
    g = torch.Generator().manual_seed(E * 1000 + M + P + N)
    A = torch.randn((1 if shared else E, M, P), generator=g)
    B = torch.randn((E, P, N), generator=g)
    got = framekernels.gemm(A, B)
    assert torch.equal(got, _definition(A, B))
    # the definition is not what a BLAS computes: the test tells the orders apart
    if P > 64:
        assert not torch.equal(got, torch.bmm(A.expand(E, -1, -1), B))


@pytest.mark.parametrize("E,K,N", [(3, 5, 37), (2, 133, 74), (2, 3, 16), (1, 1, 1), (2, 6, 3)])
def test_complex_gemm_reads_the_written_out_real_matrix_in_place(E, K, N):
    g = torch.Generator().manual_seed(E * 100 + K + N)
    Z = torch.randn((E, K, K), generator=g, dtype=torch.complex64)
    B = torch.randn((E, 2 * K, N), generator=g)
    got = framekernels.gemm_complex(Z, B)
    assert torch.equal(got, _definition(_written_out(Z), B))
    # and it is the complex product's real and imaginary parts, to float32 rounding
    X = torch.complex(B[:, :K], B[:, K:])
    want = torch.bmm(Z, X)
    scale = float(want.abs().max())
    assert float((got[:, :K] - want.real).abs().max()) < 1e-5 * scale
    assert float((got[:, K:] - want.imag).abs().max()) < 1e-5 * scale


def test_products_do_not_depend_on_the_threads():
    g = torch.Generator().manual_seed(7)
    A, B = torch.randn((3, 41, 50), generator=g), torch.randn((3, 50, 83), generator=g)
    Z = torch.randn((3, 25, 25), generator=g, dtype=torch.complex64)
    Bc = torch.randn((3, 50, 83), generator=g)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = framekernels.gemm(A, B), framekernels.gemm_complex(Z, Bc)
        torch.set_num_threads(2)
        two = framekernels.gemm(A, B), framekernels.gemm_complex(Z, Bc)
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(a, b) for a, b in zip(one, two))


def test_products_refuse_what_they_do_not_apply_to():
    A = torch.randn((2, 3, 4))
    assert framekernels.gemm(A.double(), torch.randn((2, 4, 5)).double()) is None
    assert framekernels.gemm(A, torch.randn((2, 5, 5))) is None              # inner sizes
    assert framekernels.gemm(A.requires_grad_(), torch.randn((2, 4, 5))) is None
    assert framekernels.gemm_complex(torch.randn((2, 3, 3), dtype=torch.complex64),
                                     torch.randn((2, 5, 4))) is None          # not 2K rows
    assert framekernels.gemm(torch.randn((2, 3, 0)), torch.randn((2, 0, 5))).abs().sum() == 0


def _frames(R, keys, boiling, threads, kernels=True, monkeypatch=None):
    if not kernels:
        monkeypatch.setattr(spectral, "_kernels", lambda: None)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        s = SpectralScreens(n=20, realisations=R, seed=keys, wind_direction=30.0,
                            dtype=torch.float32, boiling_timescale=0.05 if boiling else None)
        v = torch.full((R, 7), 12.0)
        return torch.cat([s.steps(v), s.steps(v[:, :5])], 1)
    finally:
        torch.set_num_threads(before)
        if not kernels:
            monkeypatch.undo()


@pytest.mark.parametrize("boiling", [False, True])
def test_a_realisations_frames_do_not_depend_on_the_batch_or_threads(boiling):
    """Realisation 2 of three (the products share out realisations) is realisation 2 alone
    (they share out rows), on one thread and on two."""
    keys = [(4, 0, r) for r in range(3)]
    three = _frames(3, keys, boiling, threads=2)
    alone = _frames(1, keys[2:], boiling, threads=2)
    alone1 = _frames(1, keys[2:], boiling, threads=1)
    assert torch.equal(three[2], alone[0]) and torch.equal(alone[0], alone1[0])


@pytest.mark.parametrize("boiling", [False, True])
def test_frames_are_the_blas_paths_to_float32_rounding(boiling, monkeypatch):
    keys = [(4, 0, r) for r in range(2)]
    ours = _frames(2, keys, boiling, threads=1)
    blas = _frames(2, keys, boiling, threads=1, kernels=False, monkeypatch=monkeypatch)
    rms = float(blas.pow(2).mean().sqrt())
    err = float((ours - blas).abs().max())
    assert 0 < err < 2e-5 * rms, (err, rms)
