"""One agent in pure JAX: its state and fused step (agent.py), the TD targets and loss (losses.py),
the Q-network (networks.py), exploration, n-step returns, prioritized replay's learner side and
the precision policy. Written for one agent; population/ vmaps it."""
