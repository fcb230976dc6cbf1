"""Optional extras (matplotlib plots, opencv videos): a missing one skips its pictures with one
warning instead of failing a run whose results do not depend on them (e.g. a bare GPU box)."""

from __future__ import annotations

import importlib.util
import sys

_warned: set[str] = set()
_EXTRA = {"cv2": "video", "av": "video", "matplotlib": "plots", "tensorboardX": "tensorboard"}


def available(module: str, purpose: str) -> bool:
    """True when `module` can be imported; otherwise warn once that `purpose` is skipped."""
    if importlib.util.find_spec(module) is not None:
        return True
    if module not in _warned:
        _warned.add(module)
        extra = _EXTRA.get(module, "all")
        print(f"warning: {module} is not installed; skipping {purpose} "
              f"(pip install 'stagejax[{extra}]')", file=sys.stderr)
    return False
