"""The exact optimum of the task: dynamic programming over (C_A, T), t and the disturbance flag."""
