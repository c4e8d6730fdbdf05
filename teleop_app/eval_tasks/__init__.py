"""dexgen eval tasks: the operator tasks in simulation with a synthetic operator (docs/eval_tasks.md)."""
