"""Object difficulty levels as settings name them (the paper's three levels, Sec. III)."""

from __future__ import annotations

#: what a level setting may be, for error messages
LEVEL_CHOICES = "1, 2, 3, mix (all three) or levels joined by + (1+2)"


def level_numbers(level: str) -> tuple[int, ...] | None:
    """The object levels a level setting draws ("mix": 1, 2 and 3; "1+2": 1 and 2), or
    None where it names none (see :data:`LEVEL_CHOICES`)."""
    if level == "mix":
        return (1, 2, 3)
    parts = str(level).split("+")
    if not all(p in ("1", "2", "3") for p in parts) or len(set(parts)) != len(parts):
        return None
    return tuple(sorted(int(p) for p in parts))
