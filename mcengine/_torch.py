"""``torch``, imported on its first use.

Importing torch costs about a second, and ``mcengine validate`` (and a plugin's declaration,
the plan, the registries) needs none of it: the component modules touch torch only inside
functions. Each of them binds ``torch`` to the object below instead of importing it; the first
attribute read imports torch and copies its namespace here, so later reads are plain module
lookups (what torch sets on itself afterwards is still found, through ``__getattr__``). Where
torch was imported before mcengine, this is torch itself.

Python 3.11's ``importlib.util.LazyLoader`` cannot do this: an ``import torch`` statement elsewhere
reads the lazy module's ``__spec__`` and so loads it.
"""
from __future__ import annotations

import sys
import types


class _Torch(types.ModuleType):
    def __getattr__(self, name):
        import torch as real

        self.__dict__.update(real.__dict__)
        return getattr(real, name)


def is_tensor(x) -> bool:
    """``isinstance(x, torch.Tensor)``, without importing torch: before torch there is no tensor."""
    real = sys.modules.get("torch")
    return real is not None and isinstance(x, real.Tensor)


torch = sys.modules.get("torch") or _Torch("torch")
