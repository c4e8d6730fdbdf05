"""The operator tasks, used by the app (the console's Task picker, the robot's scenes, the task-demo operator) and
by `dexgen eval tasks`: catalog (names, objects, success criteria, start/target grasps), scenes (the robot's start
states per task), operator (the synthetic operator: intent, inverse retargeter, glove)."""
