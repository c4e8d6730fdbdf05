"""What a fault reports: one result record per promise (its item, fault, promise, whether it held, the reaction in ms
and what was measured), and the bench's text and missed-item lines from them."""
from __future__ import annotations

from typing import Any


def fault_result(item: int, fault: str, promise: str, held: bool, reaction_ms: float | None = None,
                 **measured: Any) -> dict[str, Any]:
    return {"item": item, "fault": fault, "promise": promise, "held": held,
            "reaction_ms": None if reaction_ms is None else round(reaction_ms, 1), **measured}


def elapsed_ms(t: float | None, t0: float) -> float | None:
    return None if t is None else (t - t0) * 1e3


def round_ms(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def missed_items(results: list[dict[str, Any]]) -> list[str]:
    """One line per promise that did not hold: its item, fault, promise and what was measured."""
    lines = []
    for r in results:
        if r["held"]:
            continue
        measured = {k: v for k, v in r.items() if k not in ("item", "fault", "promise", "held")}
        lines.append(f"#{r['item']} {r['fault']}: {r['promise']} — measured {measured}")
    return lines


def format_text(result: dict[str, Any]) -> str:
    lines = [f"rig startup {result['startup_s']} s; {result['held']}/{result['measured']} promises held"]
    for r in result["faults"]:
        state = "held" if r["held"] else "FAILED"
        reaction = "" if r["reaction_ms"] is None else f" {r['reaction_ms']} ms"
        extra = {k: v for k, v in r.items() if k not in ("item", "fault", "promise", "held", "reaction_ms")}
        lines.append(f"  #{r['item']:<2} {r['fault']:36s} {state}{reaction}  {extra or ''}")
    missed = result.get("missed_items") or []
    if missed:
        lines.append(f"MISSED {len(missed)}:")
        lines.extend(f"  {line}" for line in missed)
    return "\n".join(lines)
