"""Command-line helpers shared by the benchmarks."""

from __future__ import annotations

import argparse

__all__ = ["seed_list"]


def seed_list(text: str) -> list[int]:
    """'100-119' or '11,12,40' (or both, comma-separated) as seeds (an argparse type)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-")
                if int(b) < int(a):
                    raise ValueError
                seeds += range(int(a), int(b) + 1)
            elif part:
                seeds.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds such as 100-119 or 11,12,40 (got {text!r})") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected seeds >= 0 such as 100-119 (got {text!r})")
    return seeds
