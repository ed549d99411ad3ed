"""Value checks of the keys that take a mapping or a pair (``analysis.window``,
``outputs.contrast``, ``runtime.distributed``), and the one-line error of a plugin name."""
from __future__ import annotations

from typing import Mapping

from ..registry import PluginError, resolve
from ..schema import ConfigError, FrozenMap, _fail, _known

__all__: list = []


def _check_distributed(value, path):
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null, {local_workers: N} or {address: 'tcp://host:port'}", value)
    allowed = {"local_workers", "address", "threads_per_worker"}
    _known(value, path, allowed)
    if ("local_workers" in value) == ("address" in value):
        _fail(path, "exactly one of local_workers or address", dict(value))
    out = dict(value)
    if "local_workers" in out:
        n = out["local_workers"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            _fail(f"{path}.local_workers", "a positive integer", n)
    if "address" in out and not (isinstance(out["address"], str) and "://" in out["address"]):
        _fail(f"{path}.address", "a scheduler address like 'tcp://127.0.0.1:8786'", out["address"])
    if "threads_per_worker" in out:
        n = out["threads_per_worker"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            _fail(f"{path}.threads_per_worker", "a positive integer", n)
    return FrozenMap(out)


def _check_window(value, path):
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            or value[0] < 0 or value[1] <= value[0]):
        _fail(path, "null or [start, end] in seconds with 0 <= start < end", value)
    return (float(value[0]), float(value[1]))


def _check_contrast(value, path):
    """``outputs.contrast``: null, or {every: k ≥ 1, pad: p ≥ 2, separation: [lo, hi]} (λ/D;
    hi null = the control radius, checked against the grid by the plan)."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null or {every: k, pad: p, separation: [lo, hi]}", value)
    allowed = {"every", "pad", "separation"}
    _known(value, path, allowed)
    # every 10th frame: ~4 % of a paper-scale run's time, where every frame costs ~30 %
    # (benchmarks/bench_contrast.py)
    out = {"every": value.get("every", 10), "pad": value.get("pad", 2),
           "separation": value.get("separation", [1.0, None])}
    for k, low, what in (("every", 1, "a whole number of frames >= 1 (every k-th frame of "
                                      "the analysis window)"),
                         ("pad", 2, "a whole zero-padding factor >= 2")):
        v = out[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            _fail(f"{path}.{k}", what, v)
    sep = out["separation"]
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
    if (not isinstance(sep, (list, tuple)) or len(sep) != 2 or not num(sep[0])
            or not (sep[1] is None or num(sep[1])) or sep[0] < 0
            or (sep[1] is not None and sep[1] <= sep[0])):
        _fail(f"{path}.separation", "[lo, hi] in lambda/D with 0 <= lo < hi (hi null: the "
              "control radius n/2)", sep)
    out["separation"] = (float(sep[0]), None if sep[1] is None else float(sep[1]))
    return FrozenMap(out)


def _resolve_named(family, name, path, search_dir):
    """The class of a wind or direction model or screen backend name (``path`` names the key
    in an error)."""
    try:
        return resolve(family, name, search_dir)
    except PluginError as exc:
        raise ConfigError(f"{path}: {exc}") from None

