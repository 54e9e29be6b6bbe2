"""The device side of rcpo-jax: the pure RCPO algorithm (config, networks, rollout, GAE, losses,
the Lagrange multiplier, schedules, data parallelism, ``train_step``) and the policy and
evaluator built from a trained state. Nothing here writes files or runs a host loop."""
