"""The closed loop and its integration: the rollout, its online metrics, `simulate`, the paper's example and the declared parameters."""
