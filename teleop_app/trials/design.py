"""Counterbalanced orders: Williams Latin squares (balanced for first-order carry-over) and their checks."""
from __future__ import annotations

from collections import Counter


def williams_design(n: int) -> list[list[int]]:
    """Rows of a Williams design over symbols 0..n-1: n rows for even n, 2n rows (square + mirror) for odd n.

    Row r is (first_row + r) mod n with first_row = 0, 1, n-1, 2, n-2, ...; every symbol appears once per
    row and once per column of each n×n square, and each ordered pair (a, b), a != b, follows directly
    once over the design (even n) or twice over its 2n rows (odd n: a single square cannot balance it).
    """
    if n < 1:
        raise ValueError(f"a Latin square needs at least one symbol, got n={n}")
    first: list[int] = [0]
    lo, hi = 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(s + r) % n for s in first] for r in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def is_latin(square: list[list[int]]) -> bool:
    """True if the n×n square has every symbol 0..n-1 once in each row and each column."""
    n = len(square)
    want = set(range(n))
    return all(len(row) == n and set(row) == want for row in square) and all(
        {row[c] for row in square} == want for c in range(n)
    )


def carryover_counts(rows: list[list[int]]) -> Counter[tuple[int, int]]:
    """How often each ordered pair (a, b) appears with b directly after a, over all rows."""
    counts: Counter[tuple[int, int]] = Counter()
    for row in rows:
        counts.update(zip(row, row[1:]))
    return counts


def is_carryover_balanced(rows: list[list[int]]) -> bool:
    """True if every ordered pair of distinct symbols follows directly equally often."""
    n = len(rows[0]) if rows else 0
    counts = carryover_counts(rows)
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
    return len({counts[p] for p in pairs}) <= 1 and sum(counts[(a, a)] for a in range(n)) == 0
