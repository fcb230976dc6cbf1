"""Where a result came from: config hash, library versions, device, XLA flags, git commit."""

from __future__ import annotations

# Defined once in stagejax._host (the CSV writer and the checkpoints use them too); this module
# keeps the names where the runner and the benchmarks import them.
from stagejax._host import device_info, git_commit, library_versions, provenance  # noqa: F401
