"""DiMA, stage 2 (DESIGN §4): the vision planner and the MLLM trained together, with the
distillation and the surrogate tasks; the planner alone plans afterwards, or both in dual mode."""
