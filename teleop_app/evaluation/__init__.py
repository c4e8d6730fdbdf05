"""Every evaluation of DexGen, one module each, on shared parts (docs/evaluation.md, docs/eval_tasks.md).

Evaluations (each a config dataclass and a `run_*` function; `dexgen eval NAME` in teleop_app/commands/eval.py):
  noisy     — π_exp + U(−a, a) on Anygrasp-to-Anygrasp, raw vs DexGen, with the expert / noisy / hold references
  sim       — the paper's simulated sweep: noisy and slow experts over a and α, CSV + plot
  tasks     — the operator tasks with a synthetic operator through the real node chain, teleop vs teleop + DexGen
  staged    — the multi-stage tool tasks (screwdriver, syringe); run by `tasks` when named there
  prior     — open-loop diagnostics of a checkpoint on dataset rows

Shared parts:
  anygrasp_trial    — one Anygrasp trial raw or through DexGen; RolloutSettings (noisy, sim)
  suboptimal        — the plain, hold-still, noisy and slow experts (noisy, sim)
  operator_episodes — TasksEvalConfig, conditions, seeds, the per-process worker, the task × condition × trial pool
  chain             — the retargeter → guidance → robot-decision chain in one process (tasks, staged)
  pool              — the process pool; records — CSV and JSON writing, the bootstrap interval

It sits above `controller` (it drives the teleop chain's nodes); the operator tasks themselves (catalog, scenes, the
synthetic operator) are `teleop_app.tasks`, which the app uses too.
"""
