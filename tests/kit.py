"""Where the reference kit lies (not a test file): `shared/` beside the checkout (as CI lays
it out), else /work/shared; None when neither exists (tests that need it skip)."""

from pathlib import Path

_CANDIDATES = (Path(__file__).resolve().parents[2] / "shared", Path("/work/shared"))
SHARED = next((p for p in _CANDIDATES if p.is_dir()), None)


def kit_file(*parts) -> Path | None:
    """A file of the kit, e.g. kit_file("libero10", "reference.json"), or None if absent."""
    if SHARED is None:
        return None
    path = SHARED.joinpath(*parts)
    return path if path.is_file() else None
