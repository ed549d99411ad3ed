"""A stand-in accelerator for machines without one: tensors on a device that is not the CPU,
computed by the CPU, with every host round trip recorded.

``device: cuda`` cannot be run here, but what makes code fail or stall there can be seen on
any machine: a tensor that is not on the device meeting one that is (CUDA refuses the op), a
device tensor handed to numpy or C code (refused or wrong), and the operations that make the
host wait for the device — a value read back (``.item()``, ``float(t)``, ``bool(t)``, a
data-dependent shape such as ``nonzero``, a checked factorisation) or a copy between host and
device memory. :func:`standin` registers torch's PrivateUse1 key as a Python backend named
``standin`` and returns a :class:`Recorder`; inside ``with recorder:`` tensors created on
``standin`` are :class:`DeviceTensor` wrappers around CPU tensors: each operation runs on the
wrapped tensors (so the numbers are the CPU's torch path, bit for bit), mixing a wrapper with a
CPU tensor of one or more dimensions raises as CUDA would, and each round trip is recorded with
the line that asked for it (mcengine's or a plugin's).

What it cannot stand in for: CUDA's own kernels (their rounding, their speed) and streams;
``torch.Generator(device="standin")`` is a CPU generator (the stand-in patches the class for
its process), so random draws are the CPU's. Run it in a subprocess: the backend's name is
registered once per process.
"""
from __future__ import annotations

import collections
import sys
import traceback

import torch
import torch.utils.backend_registration as _br
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten, tree_map

NAME = "standin"
aten = torch.ops.aten

#: operations whose result the host must wait for on a real device: a value read back, an
#: output whose shape depends on values, a factorisation that raises on failure
SYNCS = {aten._local_scalar_dense.default, aten.is_nonzero.default, aten.equal.default,
         aten.nonzero.default, aten.masked_select.default, aten._linalg_check_errors.default,
         aten.unique_consecutive.default, aten._unique2.default, aten.unique_dim.default,
         aten.repeat_interleave.Tensor, aten.argwhere.default}

#: indexing ops, where CUDA accepts host index tensors (copying them to the device)
_INDEX = {aten.index.Tensor, aten.index_put_.default, aten.index_put.default,
          aten._index_put_impl_.default}


def _is_standin(device) -> bool:
    return device is not None and torch.device(device).type == NAME


class DeviceTensor(torch.Tensor):
    """A tensor on the stand-in device: metadata of its own, values in ``inner`` (CPU)."""

    @staticmethod
    def __new__(cls, inner: torch.Tensor):
        out = torch.Tensor._make_wrapper_subclass(
            cls, inner.shape, dtype=inner.dtype, device=torch.device(NAME, 0),
            strides=inner.stride(), storage_offset=inner.storage_offset(),
            requires_grad=inner.requires_grad)
        out.inner = inner
        return out

    @classmethod
    def __torch_dispatch__(cls, func, types, args=(), kwargs=None):
        raise RuntimeError(f"stand-in device tensor used outside its Recorder ({func})")

    def data_ptr(self):
        raise RuntimeError("data_ptr() of a device tensor: host code cannot read device memory")

    def __repr__(self):
        return f"DeviceTensor({self.inner!r})"


_ROOT = __file__.replace("\\", "/").rsplit("/tests/", 1)[0] + "/"


def _where() -> str:
    """The innermost frame of this repository's code that asked (mcengine, a plugin under
    examples/ ...; path:line function), outside the stand-in itself."""
    for fr in reversed(traceback.extract_stack()[:-2]):
        path = fr.filename.replace("\\", "/")
        if (path.startswith(_ROOT) and "/site-packages/" not in path
                and not path.endswith("/_standin_device.py")):
            return f"{path[len(_ROOT):]}:{fr.lineno} {fr.name}"
    return "<outside the repository>"


class _Factories(TorchFunctionMode):
    """``torch.tensor`` / ``torch.as_tensor`` build their data on the host before any dispatch:
    on the stand-in device that is the host-to-device copy CUDA makes too."""

    def __init__(self, recorder):
        super().__init__()
        self.recorder = recorder

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if (func in (torch.tensor, torch.as_tensor) and _is_standin(kwargs.get("device"))
                and not (args and isinstance(args[0], torch.Tensor))):
            host = func(*args, **{**kwargs, "device": "cpu"})
            return host.to(torch.device(NAME, 0))
        return func(*args, **kwargs)


class _Dispatch(TorchDispatchMode):
    def __init__(self, recorder):
        super().__init__()
        self.recorder = recorder

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = dict(kwargs or {})
        flat, _ = tree_flatten((args, kwargs))
        ours = [a for a in flat if isinstance(a, DeviceTensor)]
        host = [a for a in flat if isinstance(a, torch.Tensor) and not isinstance(a, DeviceTensor)]
        rec = self.recorder
        target = kwargs.get("device")
        to_device = _is_standin(target)
        to_host = (func is aten._to_copy.default and target is not None
                   and torch.device(target).type == "cpu")
        if func is aten._to_copy.default:
            if ours and to_host:
                rec.note("to host", func)
            elif host and to_device:
                rec.note("to device", func)
        elif func is aten.copy_.default:
            dst, src = args[0], args[1]
            if isinstance(dst, DeviceTensor) != isinstance(src, DeviceTensor):
                rec.note("to host" if isinstance(src, DeviceTensor) else "to device", func)
        elif ours and func in _INDEX:
            if any(h.dim() > 0 for h in host):
                rec.note("to device", func)
        elif ours:
            mixed = [h for h in host if h.dim() > 0]
            if mixed:
                raise RuntimeError(
                    f"stand-in device: {func} got a host tensor of shape "
                    f"{tuple(mixed[0].shape)} beside device tensors (CUDA refuses this: "
                    f"expected all tensors on the same device) at {_where()}")
        if ours and func in SYNCS:
            rec.note("sync", func)
        if to_device:
            kwargs["device"] = torch.device("cpu")
        inner = {id(a.inner): a for a in ours}
        unwrap = lambda a: a.inner if isinstance(a, DeviceTensor) else a   # noqa: E731
        out = func(*tree_map(unwrap, args), **tree_map(unwrap, kwargs))
        # a result is on the device when made from device tensors or for it: not a copy to
        # the host, nor a copy into a host tensor
        wrap_out = (bool(ours) or to_device) and not to_host and not (
            func is aten.copy_.default and not isinstance(args[0], DeviceTensor))

        def wrap(o):
            if not isinstance(o, torch.Tensor) or not wrap_out:
                return o
            if id(o) in inner:              # in-place or out=: the caller's own tensor
                w = inner[id(o)]
                if tuple(w.shape) != tuple(o.shape) or w.stride() != o.stride():
                    raise RuntimeError(f"stand-in device: {func} changed a tensor's shape in "
                                       f"place, which the stand-in cannot follow")
                return w
            return DeviceTensor(o)

        return tree_map(wrap, out)


class Recorder:
    """The stand-in device switched on (``with recorder:``) and what it saw.

    ``events`` lists (kind, op, where) in order, kind one of ``sync``, ``to host``,
    ``to device``; ``mark()`` returns the current position so a caller can count what one
    stretch of work did (``since(mark)``).
    """

    def __init__(self):
        self.events: list = []
        self._modes = []

    def note(self, kind, func):
        self.events.append((kind, str(func), _where()))

    def mark(self) -> int:
        return len(self.events)

    def since(self, mark: int) -> collections.Counter:
        return collections.Counter((k, w) for k, _, w in self.events[mark:])

    def __enter__(self):
        self._modes = [_Factories(self), _Dispatch(self)]
        for m in self._modes:
            m.__enter__()
        return self

    def __exit__(self, *exc):
        for m in reversed(self._modes):
            m.__exit__(*exc)
        self._modes = []
        return False


_SET_UP = False


def standin() -> Recorder:
    """Register the stand-in device (once per process) and return a fresh :class:`Recorder`."""
    global _SET_UP
    if not _SET_UP:
        _br._setup_privateuseone_for_python_backend(NAME)
        real = torch.Generator

        class _Meta(type):
            def __instancecheck__(cls, obj):
                return isinstance(obj, real)

        class Generator(metaclass=_Meta):
            """torch.Generator, with the stand-in device's generators on the host."""

            def __new__(cls, device="cpu"):
                return real(device="cpu" if _is_standin(device) else device)

        torch.Generator = Generator
        _SET_UP = True
    return Recorder()


def host(x):
    """A DeviceTensor's values as a CPU tensor (outside a Recorder); anything else unchanged."""
    return x.inner if isinstance(x, DeviceTensor) else x


if __name__ == "__main__":        # a quick look: python tests/_standin_device.py
    rec = standin()
    with rec:
        a = torch.ones(3, device=NAME)
        b = (a * 2).sum()
        print(type(a).__name__, a.device, float(b), rec.events, file=sys.stderr)
